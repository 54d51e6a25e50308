"""Helpers shared by the tests that fly the SITL with an unmodified MAVSDK client."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import AsyncIterator, Callable
from typing import TypeVar

T = TypeVar("T")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def first(gen: AsyncIterator[T], pred: Callable[[T], bool], timeout_s: float) -> T:
    """First item of a MAVSDK subscription that satisfies ``pred``."""

    async def scan() -> T:
        async for item in gen:
            if pred(item):
                return item
        raise AssertionError("subscription ended")

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await gen.aclose()


async def until(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``cond`` (state owned by the simulator thread) until it holds."""
    t_end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.02)

"""The stack's one quaternion implementation: conventions and round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest

from messages.rotation import (
    matrix_to_quat,
    quat_conj,
    quat_from_euler,
    quat_mul,
    quat_normalize,
    quat_to_euler,
    quat_to_matrix,
    yaw_of_quat,
)


def _random_quats(n: int) -> np.ndarray:
    q = np.random.default_rng(3).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_yaw_of_90_degrees_turns_x_into_y() -> None:
    q = quat_from_euler(0.0, 0.0, math.pi / 2)
    assert quat_to_matrix(q) @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0])
    assert yaw_of_quat(q) == pytest.approx(math.pi / 2)


def test_matrix_round_trip_and_batch_agree_with_single() -> None:
    qs = _random_quats(50)
    batch = quat_to_matrix(qs)
    assert batch.shape == (50, 3, 3)
    for q, r in zip(qs, batch, strict=True):
        assert np.allclose(quat_to_matrix(q), r)
        assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
        back = matrix_to_quat(r)
        assert np.allclose(back, q) or np.allclose(back, -q)


def test_product_composes_rotations_and_conjugate_inverts() -> None:
    a, b = _random_quats(2)
    assert np.allclose(quat_to_matrix(quat_mul(a, b)), quat_to_matrix(a) @ quat_to_matrix(b))
    assert np.allclose(quat_mul(a, quat_conj(a)), [0.0, 0.0, 0.0, 1.0])


def test_euler_round_trip() -> None:
    for rpy in [(0.1, -0.2, 3.0), (-1.0, 0.5, -2.5), (0.0, 0.0, 0.0)]:
        assert quat_to_euler(quat_from_euler(*rpy)) == pytest.approx(rpy)


def test_invalid_quaternions_raise_and_zero_normalises_to_identity() -> None:
    for bad in ([0.0, 0.0, 0.0, 0.0], [math.nan, 0.0, 0.0, 1.0]):
        with pytest.raises(ValueError):
            quat_to_matrix(bad)
    assert np.array_equal(quat_normalize([0.0, 0.0, 0.0, 0.0]), [0.0, 0.0, 0.0, 1.0])

"""One codec registry for every adit message, shared by Zenoh payloads and MCAP channels.

A codec turns one frozen message dataclass into bytes and back. It also names the schema that
describes those bytes, in the terms MCAP and Foxglove use:

* ``schema_name``      e.g. ``foxglove.PointCloud`` or ``adit.ImuSample``
* ``schema_encoding``  ``protobuf`` (a serialized ``FileDescriptorSet``) or ``jsonschema``
* ``message_encoding`` ``protobuf`` or ``json``
* ``schema_data``      the schema bytes written into the MCAP ``Schema`` record

The Zenoh sample carries the same facts in its encoding string
(``application/protobuf;foxglove.PointCloud``), so a recorder that has never seen a topic can
still write a correct MCAP channel for it, and a replay can put the recorded bytes back on the bus
unchanged.

Every decode path raises :class:`DecodeError` (and nothing else) for truncated bytes, bytes of
another schema, or garbage; a decoded message has passed the same validation as a constructed one.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import types
import typing
from collections.abc import Callable
from typing import Any, ClassVar, Generic, Protocol, TypeVar

M = TypeVar("M")


class MessageError(Exception):
    """Base class of the codec's typed errors."""


class DecodeError(MessageError):
    """Bytes that are not a valid message of the expected schema (truncated, foreign, garbage)."""


class EncodeError(MessageError):
    """A message that cannot be encoded (non-finite float in a JSON message, wrong shape, ...)."""


class SchemaEncoding(enum.StrEnum):
    PROTOBUF = "protobuf"
    JSONSCHEMA = "jsonschema"


class MessageEncoding(enum.StrEnum):
    PROTOBUF = "protobuf"
    JSON = "json"


_ZENOH_PREFIX = {MessageEncoding.PROTOBUF: "application/protobuf", MessageEncoding.JSON:
                 "application/json"}


class Codec(Protocol[M]):
    """What the bus and the recorder need to know about one message type."""

    message_type: type[M]
    schema_name: str
    schema_encoding: SchemaEncoding
    message_encoding: MessageEncoding
    schema_data: bytes

    def encode(self, msg: M) -> bytes: ...

    def decode(self, data: bytes) -> M: ...


def zenoh_encoding(codec: Codec[Any]) -> str:
    """The Zenoh encoding string of a codec: ``<mime>;<schema name>``."""
    return f"{_ZENOH_PREFIX[codec.message_encoding]};{codec.schema_name}"


def parse_zenoh_encoding(encoding: str) -> tuple[MessageEncoding, str] | None:
    """``application/json;adit.ImuSample`` -> (JSON, ``adit.ImuSample``); None if not ours."""
    mime, _, schema = encoding.partition(";")
    for enc, prefix in _ZENOH_PREFIX.items():
        if mime == prefix and schema:
            return enc, schema
    return None


class CodecRegistry:
    """Codecs by message type and by schema name."""

    def __init__(self) -> None:
        self._by_type: dict[type, Codec[Any]] = {}
        self._by_schema: dict[str, Codec[Any]] = {}

    def register(self, codec: Codec[M]) -> Codec[M]:
        if codec.message_type in self._by_type:
            raise ValueError(f"codec for {codec.message_type.__name__} registered twice")
        self._by_type[codec.message_type] = codec
        known = self._by_schema.get(codec.schema_name)
        if known is not None and known.schema_data != codec.schema_data:
            raise ValueError(f"schema {codec.schema_name} registered with two definitions")
        self._by_schema.setdefault(codec.schema_name, codec)
        return codec

    def for_type(self, message_type: type[M]) -> Codec[M]:
        try:
            return self._by_type[message_type]
        except KeyError:
            raise KeyError(f"no codec registered for {message_type.__name__}") from None

    def for_schema(self, schema_name: str) -> Codec[Any] | None:
        return self._by_schema.get(schema_name)

    def types(self) -> list[type]:
        return list(self._by_type)

    def codecs(self) -> list[Codec[Any]]:
        return list(self._by_type.values())


REGISTRY = CodecRegistry()


def codec_for(message_type: type[M]) -> Codec[M]:
    return REGISTRY.for_type(message_type)


def encode(msg: Any) -> bytes:
    return REGISTRY.for_type(type(msg)).encode(msg)


def decode(message_type: type[M], data: bytes) -> M:
    return REGISTRY.for_type(message_type).decode(data)


# --------------------------------------------------------------------------------------------
# JSON codec, generated from the dataclass's type hints.
#
# Supported field types: int, float, bool, str, StrEnum/IntEnum, fixed tuples of those,
# variable tuples ``tuple[X, ...]``, nested message dataclasses, ``dict[str, int|float|str]``,
# and ``X | None``. A decoded object must have exactly the dataclass's keys with the right types:
# a JSON message of another schema therefore fails on its keys, never decodes as something else.
# --------------------------------------------------------------------------------------------

_Conv = Callable[[Any, str], Any]


def _fail(path: str, want: str, got: Any) -> typing.NoReturn:
    raise DecodeError(f"{path}: expected {want}, got {type(got).__name__} {got!r:.60}")


def _int_conv(v: Any, path: str) -> int:
    if type(v) is not int:
        _fail(path, "integer", v)
    return v


def _float_conv(v: Any, path: str) -> float:
    t = type(v)
    if t is float:
        return v
    if t is int:
        try:
            return float(v)
        except OverflowError:
            _fail(path, "number in float range", v)
    _fail(path, "number", v)


def _bool_conv(v: Any, path: str) -> bool:
    if type(v) is not bool:
        _fail(path, "boolean", v)
    return v


def _str_conv(v: Any, path: str) -> str:
    if type(v) is not str:
        _fail(path, "string", v)
    return v


def _enum_conv(enum_type: type[enum.Enum]) -> _Conv:
    def conv(v: Any, path: str) -> Any:
        try:
            return enum_type(v)
        except (ValueError, TypeError):
            _fail(path, f"one of {[e.value for e in enum_type]}", v)
    return conv


_Enc = Callable[[Any], Any]


def _same(v: Any) -> Any:
    return v


def _to_float(v: Any) -> float:
    return float(v)


def _float_tuple_conv(n: int | None) -> _Conv:
    """Fast path for vectors/matrices of floats, the bulk of state-sized messages."""

    def conv(v: Any, path: str) -> tuple[float, ...]:
        if type(v) is not list or (n is not None and len(v) != n):
            _fail(path, "array" if n is None else f"array of {n} numbers", v)
        try:
            out = tuple(map(float, v))
        except (TypeError, ValueError, OverflowError):
            _fail(path, "array of numbers", v)
        for x in v:
            if type(x) not in (float, int):
                _fail(path, "array of numbers", v)
        return out
    return conv


def _json_converter(hint: Any) -> tuple[_Conv, _Enc, dict[str, Any]]:
    """(decode converter, encode converter, JSON schema) for one type hint."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is int:
        return _int_conv, _same, {"type": "integer"}
    if hint is float:
        return _float_conv, _to_float, {"type": "number"}
    if hint is bool:
        return _bool_conv, _same, {"type": "boolean"}
    if hint is str:
        return _str_conv, _same, {"type": "string"}
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        values = [e.value for e in hint]
        kind = "string" if all(isinstance(v, str) for v in values) else "integer"
        return _enum_conv(hint), _enum_value, {"type": kind, "enum": values}
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        spec = _JsonSpec.of(hint)
        return spec.from_obj, spec.to_obj, spec.schema
    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if len(non_none) != 1 or len(args) != 2:
            raise TypeError(f"unsupported union {hint}")
        inner, inner_enc, inner_schema = _json_converter(non_none[0])

        def opt(v: Any, path: str) -> Any:
            return None if v is None else inner(v, path)

        def opt_enc(v: Any) -> Any:
            return None if v is None else inner_enc(v)
        return opt, opt_enc, {"anyOf": [inner_schema, {"type": "null"}]}
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            if args[0] is float:
                return (_float_tuple_conv(None), _float_list,
                        {"type": "array", "items": {"type": "number"}})
            item, item_enc, item_schema = _json_converter(args[0])

            def var_tuple(v: Any, path: str) -> tuple:
                if type(v) is not list:
                    _fail(path, "array", v)
                return tuple([item(x, path) for x in v])

            def var_enc(v: Any) -> list:
                return [item_enc(x) for x in v]
            return var_tuple, var_enc, {"type": "array", "items": item_schema}
        n = len(args)
        if all(a is float for a in args):
            return (_float_tuple_conv(n), _float_list_of(n),
                    {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n})
        convs = [_json_converter(a) for a in args]

        def fixed_tuple(v: Any, path: str) -> tuple:
            if type(v) is not list or len(v) != n:
                _fail(path, f"array of {n}", v)
            return tuple([c(x, path) for (c, _, _), x in zip(convs, v, strict=True)])

        def fixed_enc(v: Any) -> list:
            if len(v) != n:
                raise EncodeError(f"expected {n} items, got {len(v)}")
            return [e(x) for (_, e, _), x in zip(convs, v, strict=True)]
        return fixed_tuple, fixed_enc, {"type": "array", "items": [s for _, _, s in convs],
                                        "minItems": n, "maxItems": n}
    if origin is dict:
        if args[0] is not str:
            raise TypeError(f"dict keys must be str in {hint}")
        val, val_enc, val_schema = _json_converter(args[1])

        def mapping(v: Any, path: str) -> dict:
            if type(v) is not dict:
                _fail(path, "object", v)
            return {k: val(x, f"{path}.{k}") for k, x in v.items()}

        def mapping_enc(v: Any) -> dict:
            return {str(k): val_enc(x) for k, x in v.items()}
        return mapping, mapping_enc, {"type": "object", "additionalProperties": val_schema}
    raise TypeError(f"unsupported field type {hint!r}")


def _enum_value(v: Any) -> Any:
    return v.value


def _float_list(v: Any) -> list[float]:
    return [float(x) for x in v]


def _float_list_of(n: int) -> _Enc:
    def enc(v: Any) -> list[float]:
        if len(v) != n:
            raise EncodeError(f"expected {n} numbers, got {len(v)}")
        return [float(x) for x in v]
    return enc


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-finite number {name} is not valid JSON")


class _JsonSpec:
    """Per-dataclass JSON conversion and schema, built once from the type hints."""

    _cache: ClassVar[dict[type, _JsonSpec]] = {}

    def __init__(self, cls: type) -> None:
        hints = typing.get_type_hints(cls)
        self.cls = cls
        self.fields = [f.name for f in dataclasses.fields(cls)]
        self.keys = frozenset(self.fields)
        self.convs: list[tuple[str, _Conv]] = []
        self.encs: list[tuple[str, _Enc]] = []
        props: dict[str, Any] = {}
        for name in self.fields:
            conv, enc, schema = _json_converter(hints[name])
            self.convs.append((name, conv))
            self.encs.append((name, enc))
            props[name] = schema
        self.schema: dict[str, Any] = {
            "type": "object",
            "properties": props,
            "required": self.fields,
            "additionalProperties": False,
        }
        doc = (cls.__doc__ or "").strip()
        if doc:
            self.schema["description"] = doc.splitlines()[0]

    @classmethod
    def of(cls, message_type: type) -> _JsonSpec:
        spec = cls._cache.get(message_type)
        if spec is None:
            spec = cls._cache[message_type] = _JsonSpec(message_type)
        return spec

    def to_obj(self, msg: Any) -> dict[str, Any]:
        return {name: enc(getattr(msg, name)) for name, enc in self.encs}

    def from_obj(self, obj: Any, path: str = "") -> Any:
        if type(obj) is not dict:
            _fail(path or self.cls.__name__, "object", obj)
        if obj.keys() != self.keys:
            missing = sorted(self.keys - obj.keys())
            extra = sorted(obj.keys() - self.keys)
            raise DecodeError(
                f"{path or self.cls.__name__}: not a {self.cls.__name__} "
                f"(missing {missing}, unexpected {extra})"
            )
        kwargs = {name: conv(obj[name], name) for name, conv in self.convs}
        try:
            return self.cls(**kwargs)
        except (ValueError, TypeError) as exc:  # the dataclass's own validation
            raise DecodeError(f"{self.cls.__name__}: {exc}") from exc


class JsonCodec(Generic[M]):
    """JSON codec with a generated JSON schema for one of our own message dataclasses."""

    schema_encoding = SchemaEncoding.JSONSCHEMA
    message_encoding = MessageEncoding.JSON

    def __init__(self, message_type: type[M], schema_name: str) -> None:
        self.message_type = message_type
        self.schema_name = schema_name
        self._spec = _JsonSpec.of(message_type)
        schema = dict(self._spec.schema)
        schema["title"] = schema_name
        self.schema_data = json.dumps(schema, sort_keys=True).encode()

    def encode(self, msg: M) -> bytes:
        if type(msg) is not self.message_type:
            raise EncodeError(f"{self.schema_name} codec given a {type(msg).__name__}")
        try:
            return json.dumps(self._spec.to_obj(msg), allow_nan=False,
                              separators=(",", ":")).encode()
        except (ValueError, TypeError, AttributeError) as exc:
            raise EncodeError(f"{self.schema_name}: {exc}") from exc

    def decode(self, data: bytes) -> M:
        try:
            obj = json.loads(data, parse_constant=_reject_constant)
        except (ValueError, UnicodeDecodeError, TypeError, RecursionError) as exc:
            raise DecodeError(f"{self.schema_name}: not JSON ({exc})") from exc
        return self._spec.from_obj(obj, self.schema_name)


def json_message(schema_name: str) -> Callable[[type[M]], type[M]]:
    """Class decorator: register a frozen dataclass as a JSON message ``schema_name``."""

    def wrap(cls: type[M]) -> type[M]:
        if not (dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):  # type: ignore[attr-defined]
            raise TypeError(f"{cls.__name__} must be a frozen dataclass")
        REGISTRY.register(JsonCodec(cls, schema_name))
        return cls

    return wrap


# --------------------------------------------------------------------------------------------
# Protobuf helpers for the Foxglove well-known schemas.
# --------------------------------------------------------------------------------------------


def file_descriptor_set(message_class: Any) -> bytes:
    """Serialized ``FileDescriptorSet`` of a protobuf message class and all its dependencies."""
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: Any) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        fds.file.append(proto)

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString()


class ProtobufCodec(Generic[M]):
    """Codec over a protobuf message class with explicit to/from converters.

    ``from_proto`` must validate what it reads (raise ValueError/TypeError on nonsense); the
    codec also rejects bytes that carry fields the schema does not know, which is what bytes of
    another schema usually look like to a protobuf parser.
    """

    schema_encoding = SchemaEncoding.PROTOBUF
    message_encoding = MessageEncoding.PROTOBUF

    def __init__(
        self,
        message_type: type[M],
        proto_class: Any,
        to_proto: Callable[[M], Any],
        from_proto: Callable[[Any], M],
    ) -> None:
        self.message_type = message_type
        self.proto_class = proto_class
        self.schema_name = proto_class.DESCRIPTOR.full_name
        self.schema_data = file_descriptor_set(proto_class)
        self._to_proto = to_proto
        self._from_proto = from_proto

    def encode(self, msg: M) -> bytes:
        if type(msg) is not self.message_type:
            raise EncodeError(f"{self.schema_name} codec given a {type(msg).__name__}")
        try:
            return self._to_proto(msg).SerializeToString()
        except (ValueError, TypeError) as exc:
            raise EncodeError(f"{self.schema_name}: {exc}") from exc

    def decode(self, data: bytes) -> M:
        from google.protobuf.message import DecodeError as PbDecodeError
        from google.protobuf.unknown_fields import UnknownFieldSet

        pb = self.proto_class()
        try:
            pb.ParseFromString(data)
        except (PbDecodeError, RuntimeError, ValueError, TypeError) as exc:
            raise DecodeError(f"{self.schema_name}: malformed protobuf ({exc})") from exc
        if len(UnknownFieldSet(pb)) or _has_unknown_nested(pb):
            raise DecodeError(f"{self.schema_name}: bytes carry fields outside the schema")
        try:
            return self._from_proto(pb)
        except DecodeError:
            raise
        except (ValueError, TypeError, KeyError, IndexError) as exc:
            raise DecodeError(f"{self.schema_name}: {exc}") from exc


def _has_unknown_nested(pb: Any) -> bool:
    from google.protobuf.descriptor import FieldDescriptor
    from google.protobuf.unknown_fields import UnknownFieldSet

    for field, value in pb.ListFields():
        if field.type != FieldDescriptor.TYPE_MESSAGE:
            continue
        items = value if field.is_repeated else [value]
        for item in items:
            if len(UnknownFieldSet(item)) or _has_unknown_nested(item):
                return True
    return False


def protobuf_message(
    proto_class: Any, to_proto: Callable[[Any], Any], from_proto: Callable[[Any], Any]
) -> Callable[[type[M]], type[M]]:
    """Register ``cls`` as carried in the protobuf schema ``proto_class``."""

    def wrap(cls: type[M]) -> type[M]:
        REGISTRY.register(ProtobufCodec(cls, proto_class, to_proto, from_proto))
        return cls

    return wrap

"""Feature schemas: the ordered ``{name: dimension}`` layout of a flat state vector."""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator, Mapping

from trainer.spec.limits import MAX_NAME_LENGTH
from trainer.spec.prescan import KEYWORDS, NONFINITE_NAMES, PYTHON_WORDS

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


class FeatureSchema(Mapping[str, int]):
    """Ordered mapping ``name -> dimension``; features lie contiguously in this order.

    A state tensor for the schema has shape ``(B, D)`` with ``D = schema.dim``;
    feature ``name`` is ``state[:, schema.slice(name)]``. Immutable and hashable.
    Invalid schemas (bad names, dimensions < 1) raise ``ValueError``: a schema comes
    from an environment's code, not from a user.
    """

    __slots__ = ("_dims", "_offsets", "_dim")

    def __init__(self, features: Mapping[str, int] | Iterable[tuple[str, int]]) -> None:
        items = list(features.items()) if isinstance(features, Mapping) else list(features)
        if not items:
            raise ValueError("a feature schema needs at least one feature")
        dims: dict[str, int] = {}
        offsets: dict[str, int] = {}
        offset = 0
        for name, dim in items:
            if not isinstance(name, str) or not _NAME.match(name) or len(name) > MAX_NAME_LENGTH:
                raise ValueError(f"invalid feature name {name!r}")
            if name in KEYWORDS or name in PYTHON_WORDS or name.lower() in NONFINITE_NAMES:
                raise ValueError(f"feature name {name!r} is a reserved word")
            if name in dims:
                raise ValueError(f"duplicate feature name {name!r}")
            if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
                raise ValueError(f"feature {name!r} needs an integer dimension >= 1, got {dim!r}")
            dims[name] = dim
            offsets[name] = offset
            offset += dim
        self._dims = dims
        self._offsets = offsets
        self._dim = offset

    @classmethod
    def coerce(cls, schema: FeatureSchema | Mapping[str, int]) -> FeatureSchema:
        """Accept a schema or a plain ``{name: dim}`` dict."""
        return schema if isinstance(schema, FeatureSchema) else cls(schema)

    @property
    def dim(self) -> int:
        """Total width ``D`` of a state vector."""
        return self._dim

    def offset(self, name: str) -> int:
        return self._offsets[name]

    def slice(self, name: str) -> slice:
        start = self._offsets[name]
        return slice(start, start + self._dims[name])

    def to_dict(self) -> dict[str, int]:
        return dict(self._dims)

    def __getitem__(self, name: str) -> int:
        return self._dims[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._dims)

    def __len__(self) -> int:
        return len(self._dims)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, FeatureSchema):
            return list(self._dims.items()) == list(other._dims.items())
        if isinstance(other, Mapping):
            return list(self._dims.items()) == list(other.items())
        return NotImplemented

    def __hash__(self) -> int:
        return hash(tuple(self._dims.items()))

    def __repr__(self) -> str:
        return f"FeatureSchema({self._dims!r})"


# What the compiler takes for a schema: a FeatureSchema, or its {name: width} mapping.
SchemaLike = FeatureSchema | Mapping[str, int]

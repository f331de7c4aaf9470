"""Config fields declared once: each carries its default, its bounds and one line of help.

A trainer config is a plain dataclass whose fields are ``knob``s::

    hidden: int = knob(128, ge=4, le=MAX_HIDDEN, doc="actor and critic width")

The bounds and the help live in the field's metadata (``dataclasses.field(metadata=...)``).
``overrides_model`` builds from a config class the pydantic model of its overrides (every field
optional, None: the config's default), the bounds as constraints and the help as description.
That one model checks the overrides of ``trainer.pipelines.train_library.make_config`` (so the
CLI's ``--set``, strictly: a number where a number goes) and is what a job's ``hyperparameters``
are (``service.jobs.params.config_overrides``, and so the OpenAPI schema; a job may only narrow
a bound, ``tighten``): the limits cannot drift apart. ``within`` lends a field's bounds to a
field declared elsewhere (a job's top-level ``steps``, with its own default).

The limits below keep one run from asking for unbounded work. Bounds are checked on overrides,
not when a config is built directly (a test may go below them). Imports nothing else from trainer.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from collections.abc import Collection, Mapping
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

MAX_INT = 2**31 - 1  # as service.schemas.MAX_INT: an int every JSON client reads exactly
MAX_PRETRAIN_STEPS = 5_000_000
MAX_FINETUNE_STEPS = 1_000_000
MAX_DYNAMICS_STEPS = 50_000  # per ensemble member, as pretraining's dynamics_steps
MAX_SKILL_DIM = 64
MAX_HIDDEN = 1024
MAX_ENVS = 1024
MAX_BATCH = 4096
MAX_BUFFER = 2_000_000

T = TypeVar("T")
M = TypeVar("M", bound=BaseModel)
_KNOB = "knob"


@dataclasses.dataclass(frozen=True)
class Bounds:
    """Inclusive (ge, le) and exclusive (gt, lt) bounds of a number; None: unbounded."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None

    def kwargs(self) -> dict[str, float]:
        """As pydantic ``Field`` keywords."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}

    def tightened(self, other: Bounds) -> Bounds:
        """These bounds and ``other``'s, which may only narrow them."""
        mine, theirs = self.kwargs(), other.kwargs()
        for key, value in theirs.items():
            old = mine.get(key)
            if old is not None and (value < old if key in ("ge", "gt") else value > old):
                raise ValueError(f"{key}={value} widens the declared {key}={old}")
        return Bounds(**{**mine, **theirs})


@dataclasses.dataclass(frozen=True)
class Knob:
    doc: str
    bounds: Bounds


def knob(
    default: T,
    *,
    doc: str,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
) -> T:
    """A config field: its default, its bounds and one line of help (typed as its default)."""
    meta = {_KNOB: Knob(doc, Bounds(ge=ge, gt=gt, le=le, lt=lt))}
    got: T = dataclasses.field(default=default, metadata=meta)
    return got


def knob_of(cls: type, name: str) -> Knob:
    """The declaration of field ``name`` of config ``cls`` (no help and no bounds if it has none)."""
    got = {f.name: f for f in dataclasses.fields(cls)}[name].metadata.get(_KNOB)
    return got if isinstance(got, Knob) else Knob("", Bounds())


def within(cls: type, name: str) -> Any:
    """Field ``name``'s bounds as a constraint (a pydantic ``FieldInfo``), for a field declared
    elsewhere with its own default: ``Annotated[int, within(FinetuneConfig, "steps")]``."""
    b = knob_of(cls, name).bounds
    return Field(ge=b.ge, gt=b.gt, le=b.le, lt=b.lt)


class Overrides(BaseModel):
    """Unknown fields are refused, and so are non-finite floats."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def overrides_model(
    cls: type,
    *,
    name: str | None = None,
    exclude: Collection[str] = (),
    base: type[M] = Overrides,  # type: ignore[assignment]
    tighten: Mapping[str, Bounds] | None = None,
    doc: str | None = None,
    module: str = __name__,
) -> type[M]:
    """The pydantic model of the overrides of config ``cls``: every field but ``exclude``, of
    the field's type or None (None: the default), within its declared bounds (narrowed by
    ``tighten``), described by its help. ``name`` and ``doc`` are the model's (its JSON schema
    title and description); ``module`` the one that holds it as ``name`` (so it pickles)."""
    hints = typing.get_type_hints(cls)
    tighten = tighten or {}
    unknown = set(tighten) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise ValueError(f"tighten names no field of {cls.__name__}: {sorted(unknown)}")
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        k = knob_of(cls, f.name)
        b = k.bounds.tightened(tighten[f.name]) if f.name in tighten else k.bounds
        fields[f.name] = (
            hints[f.name] | None,
            Field(None, description=k.doc or None, **b.kwargs()),  # type: ignore[call-overload]
        )
    return create_model(
        name or f"{cls.__name__}Overrides", __base__=base, __doc__=doc, __module__=module, **fields
    )


@functools.cache
def _checker(cls: type, exclude: tuple[str, ...]) -> type[BaseModel]:
    return overrides_model(cls, exclude=exclude)


def check_overrides(
    cls: type, values: Mapping[str, Any], *, what: str, exclude: tuple[str, ...] = ()
) -> dict[str, Any]:
    """``values`` checked against config ``cls``'s declaration, strictly (JSON true is no
    number, 1.5 no int; an int is a fine float): unknown names, wrong types and values out of
    bounds are ``ValueError``s naming the field. Returns the values as the config takes them."""
    model = _checker(cls, tuple(exclude))
    unknown = sorted(set(values) - set(model.model_fields))
    if unknown:
        valid = ", ".join(sorted(model.model_fields))
        raise ValueError(f"unknown {what} {unknown}; valid: {valid}")
    try:
        checked = model.model_validate(dict(values), strict=True)
    except ValidationError as e:
        problems = [
            f"hyperparameter {'.'.join(map(str, err['loc']))}: {err['msg']} (got {err['input']!r})"
            for err in e.errors()
        ]
        raise ValueError("; ".join(problems)) from None
    return checked.model_dump(include=set(values))

"""The replay buffer of pretraining and finetuning: a fixed-size ring of named tensors."""

from __future__ import annotations

from collections.abc import Mapping

import torch


class ReplayBuffer:
    """Fixed-size ring of transitions kept as preallocated float32 tensors, one per field.

    ``fields`` maps each field's name to the shape of one transition's entry (an int for a
    vector, ``()`` for a scalar); ``sample`` returns the fields in this order. Once full, new
    transitions overwrite the oldest. ``sample`` makes one draw of ``batch`` uniform indices
    from the caller's generator, so a seeded run replays the same batches.
    """

    def __init__(self, capacity: int, fields: Mapping[str, int | tuple[int, ...]]) -> None:
        self.capacity = capacity
        self._data = {
            name: torch.zeros(capacity, *((shape,) if isinstance(shape, int) else shape))
            for name, shape in fields.items()
        }
        self.size = 0
        self._next = 0

    @property
    def fields(self) -> tuple[str, ...]:
        """The field names, in the order ``sample`` returns them."""
        return tuple(self._data)

    def add(self, **values: torch.Tensor) -> None:
        """Append a batch of transitions: one (n, ...) tensor per field, by name."""
        if values.keys() != self._data.keys():
            raise ValueError(
                f"add() takes the fields {', '.join(self._data)}, got {', '.join(values)}"
            )
        n = next(iter(values.values())).shape[0]
        idx = (torch.arange(n) + self._next) % self.capacity
        for name, store in self._data.items():
            store[idx] = values[name]
        self._next = (self._next + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch: int, gen: torch.Generator) -> tuple[torch.Tensor, ...]:
        """``batch`` transitions drawn uniformly with replacement, one tensor per field."""
        idx = torch.randint(0, self.size, (batch,), generator=gen)
        return tuple(store[idx] for store in self._data.values())

    def held(self, name: str) -> torch.Tensor:
        """A field's entries of every transition held (the first ``size`` rows of the ring)."""
        return self._data[name][: self.size]

    def latest(self, n: int) -> torch.Tensor:
        """Indices of the n most recent transitions (fewer if the buffer holds fewer)."""
        n = min(n, self.size)
        return (self._next - 1 - torch.arange(n)) % self.capacity

    def __getitem__(self, name: str) -> torch.Tensor:
        """A field's whole storage, ``capacity`` rows (index it with ``latest``)."""
        return self._data[name]


class Reservoir:
    """A uniform sample of ``capacity`` transitions from a whole stream (Vitter's algorithm R).

    Unlike the ring, which keeps the newest transitions, every transition of the run is kept
    with the same probability, so a library's stored sample covers early exploration and late
    skills alike. Draws come from the reservoir's own generator: keeping a sample never changes
    the random stream of the training it watches.
    """

    def __init__(
        self, capacity: int, fields: Mapping[str, int | tuple[int, ...]], seed: int
    ) -> None:
        self._ring = ReplayBuffer(capacity, fields)
        self._gen = torch.Generator().manual_seed(seed)
        self.seen = 0

    def add(self, **values: torch.Tensor) -> None:
        n = next(iter(values.values())).shape[0]
        cap = self._ring.capacity
        fill = max(0, min(n, cap - self._ring.size))
        if fill:
            self._ring.add(**{k: v[:fill] for k, v in values.items()})
        if fill < n:
            # Transition number seen + i replaces a uniform slot with probability cap / (seen+i+1).
            i = torch.arange(fill, n)
            j = torch.rand(len(i), generator=self._gen, dtype=torch.float64) * (self.seen + i + 1)
            for row, slot in zip(i.tolist(), j.long().tolist(), strict=True):
                if slot < cap:  # in stream order, so a later transition wins a shared slot
                    for name in self._ring.fields:
                        self._ring[name][slot] = values[name][row]
        self.seen += n

    def contents(self) -> dict[str, torch.Tensor]:
        """The sample held, one (size, ...) tensor per field (copies)."""
        return {name: self._ring.held(name).clone() for name in self._ring.fields}

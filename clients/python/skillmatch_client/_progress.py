"""The progress bar of ``jobs.wait(progress=True)``: tqdm when installed, else a plain one
on stderr (a redrawn line on a terminal, a line per 10 % or status change otherwise)."""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, Any, Protocol, TextIO

if TYPE_CHECKING:
    from skillmatch_client.types import Job


class JobProgressBar(Protocol):
    def update(self, job: Job) -> None: ...

    def close(self) -> None: ...


def _numbers(job: Job) -> tuple[int, int | None]:
    p = job.progress
    if p is None:
        return 0, None
    return int(p.step), (int(p.total) if p.total else None)


class TqdmBar:
    def __init__(self, desc: str, file: TextIO | None = None) -> None:
        from tqdm import tqdm

        self._bar: Any = tqdm(
            total=None,
            desc=desc,
            unit="step",
            dynamic_ncols=True,
            file=file if file is not None else sys.stderr,
            leave=True,
        )

    def update(self, job: Job) -> None:
        step, total = _numbers(job)
        if total is not None and self._bar.total != total:
            self._bar.total = total
        if step >= self._bar.n:
            self._bar.update(step - self._bar.n)
        self._bar.set_postfix_str(job.status, refresh=True)

    def close(self) -> None:
        self._bar.close()


class PlainBar:
    """No-dependency fallback."""

    width = 30

    def __init__(self, desc: str, file: TextIO | None = None) -> None:
        self.desc = desc
        self.file = file if file is not None else sys.stderr
        self.tty = bool(getattr(self.file, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self._last: tuple[str, int] | None = None
        self._open = False

    def _line(self, job: Job) -> tuple[str, int]:
        step, total = _numbers(job)
        elapsed = time.monotonic() - self.t0
        if total:
            frac = min(1.0, step / total)
            filled = int(self.width * frac)
            bar = "#" * filled + "-" * (self.width - filled)
            return (
                f"{self.desc} [{bar}] {frac * 100:5.1f}% {step}/{total} "
                f"{job.status} {elapsed:.0f}s",
                int(frac * 10),
            )
        return f"{self.desc} {step} steps {job.status} {elapsed:.0f}s", -1

    def update(self, job: Job) -> None:
        text, decile = self._line(job)
        if self.tty:
            self.file.write("\r" + text.ljust(79))
            self._open = True
        else:
            key = (job.status, decile)
            if key == self._last:
                return
            self._last = key
            self.file.write(text + "\n")
        self.file.flush()

    def close(self) -> None:
        if self._open:
            self.file.write("\n")
            self.file.flush()
            self._open = False


def make_bar(desc: str, file: TextIO | None = None, *, prefer_tqdm: bool = True) -> JobProgressBar:
    if prefer_tqdm:
        try:
            return TqdmBar(desc, file)
        except ImportError:
            pass
    return PlainBar(desc, file)

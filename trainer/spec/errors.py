"""The one error type of the spec language."""

from __future__ import annotations

from typing import Any

Span = tuple[int, int]

#: Every code a :class:`SpecError` may carry.
ERROR_CODES: frozenset[str] = frozenset(
    {
        "syntax",  # the text is not an expression of the grammar
        "unknown_name",  # a feature or component that does not exist
        "unknown_function",  # a call of a function the language does not have
        "arity",  # a function called with the wrong number of arguments
        "type",  # scalar where a vector is needed or the other way round
        "dimension",  # vectors of different dimensions combined
        "index",  # a component index out of range, or not an integer literal
        "number",  # a literal that is not a finite float (1e999, nan, inf)
        "limit",  # a size limit exceeded (length, nodes, depth, waypoints)
        "invalid_task",  # the task JSON does not match the task models
    }
)


class SpecError(Exception):
    """A problem with a task or an expression, phrased for the user who wrote it.

    ``span`` is a pair of 0-based character offsets ``(start, end)`` into the
    expression source; ``location`` is the JSON path of the expression (or field)
    inside the task, e.g. ``"waypoints[1].reward"``. When a span is known the
    message ends with the position, so the message alone names the problem and
    where it is.
    """

    code: str
    message: str
    span: Span | None
    location: str | None

    def __init__(
        self, code: str, message: str, span: Span | None = None, location: str | None = None
    ) -> None:
        if code not in ERROR_CODES:
            raise ValueError(f"unknown SpecError code {code!r}")
        self._text = message
        self.code = code
        self.message = message if span is None else f"{message} (at position {span[0]})"
        self.span = span
        self.location = location
        super().__init__(code, self.message, span, location)

    def with_location(self, location: str) -> SpecError:
        """The same error, placed at ``location`` in the task (an inner location is kept)."""
        loc = location if self.location is None else f"{location}.{self.location}"
        err = SpecError(self.code, self._text, self.span, loc)
        return err.with_traceback(self.__traceback__)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: ``{"code", "message", "span", "location"}``."""
        return {
            "code": self.code,
            "message": self.message,
            "span": list(self.span) if self.span is not None else None,
            "location": self.location,
        }

    def render(self, source: str) -> str:
        """The message with the source line and a caret under the span (for CLIs)."""
        head = str(self)
        if self.span is None:
            return head
        start, end = self.span
        line_start = source.rfind("\n", 0, start) + 1
        line_end = source.find("\n", start)
        if line_end == -1:
            line_end = len(source)
        line = source[line_start:line_end]
        width = max(1, min(end, line_end) - start)
        return f"{head}\n  {line}\n  {' ' * (start - line_start)}{'^' * width}"

    def __str__(self) -> str:
        if not self.location or self.message.startswith(f"{self.location}:"):
            return self.message
        return f"{self.location}: {self.message}"

    def __repr__(self) -> str:
        return (
            f"SpecError(code={self.code!r}, message={self.message!r}, "
            f"span={self.span!r}, location={self.location!r})"
        )

    def __reduce__(self) -> tuple[Any, ...]:
        return (SpecError, (self.code, self._text, self.span, self.location))

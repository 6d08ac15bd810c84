"""The refusal of identification: :class:`IdentifyError` with a short problem code."""

from __future__ import annotations


class IdentifyError(ValueError):
    """Identification refused: ``problem`` is a short code, the message says why and the fix.

    Codes: ``"time"`` (non-monotonic or non-finite time), ``"short"`` (too little usable
    data), ``"excitation"`` (no usable manoeuvre), ``"data"`` (bad arrays), ``"fit"``
    (the optimiser found no model).
    """

    def __init__(self, problem: str, message: str) -> None:
        self.problem = problem
        super().__init__(message)

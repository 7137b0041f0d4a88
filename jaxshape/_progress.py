"""The one progress convention of every long-running public function and CLI command.

Every such function takes ``progress``:

- ``False`` or ``None`` (the default): silent;
- ``True``: a tqdm progress bar on standard error (it closes when the call ends, also on
  an error);
- a callable ``progress(done, total, message)``: called at the same points the bar
  updates, with ``done`` the units of work finished so far (int), ``total`` the planned
  units (int, or ``None`` when unknown) and ``message`` a one-line status (str, possibly
  empty), e.g. ``"value 3.2e-4"``.

Anything else is a `TypeError` naming the function. Library code uses `Progress`::

    with Progress(progress, total=n, desc="optimize_command") as bar:
        for k in range(n):
            ...
            bar.update(1, value=f"{v:.3e}")
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

ProgressLike = bool | None | Callable[[int, int | None, str], Any]


def check_progress(progress, where: str) -> None:
    """Raise a `TypeError` (naming ``where``) unless ``progress`` follows the convention."""
    if progress is None or isinstance(progress, bool) or callable(progress):
        return
    raise TypeError(f"{where}: progress = {progress!r} is invalid: must be True (a tqdm bar), "
                    "False/None (silent) or a callable progress(done, total, message)")


class Progress:
    """A context manager over the convention: `update` advances by ``n`` units and
    shows ``status`` items (``key=value``) as the bar's postfix or the callable's message."""

    def __init__(self, progress: ProgressLike, total: int | None = None, *, desc: str = "",
                 where: str | None = None):
        check_progress(progress, where or desc or "progress")
        self._cb = progress if callable(progress) and progress is not True else None
        self._show = progress is True
        self.total = total
        self.desc = desc
        self.done = 0
        self._bar = None

    @property
    def active(self) -> bool:
        return self._show or self._cb is not None

    def __enter__(self) -> "Progress":
        if self._show:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=self.total, desc=self.desc, leave=False)
        return self

    def update(self, n: int = 1, message: str = "", **status) -> None:
        """Advance by ``n`` units; ``message`` and ``status`` (formatted ``k=v``) describe
        the current state."""
        self.done += int(n)
        text = ", ".join([message] * bool(message)
                         + [f"{k} {v}" for k, v in status.items()])
        if self._bar is not None:
            self._bar.update(int(n))
            if status:
                self._bar.set_postfix({k: str(v) for k, v in status.items()}, refresh=False)
            elif message:
                self._bar.set_postfix_str(message, refresh=False)
        elif self._cb is not None:
            self._cb(self.done, self.total, text)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

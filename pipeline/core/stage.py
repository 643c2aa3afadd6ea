"""The stage contract: what a stage tells the runner, and nothing else.

    from pipeline.core.stage import StageDef

    STAGE = StageDef(
        name="solve", needs=("ingest",),
        layers=lambda take, config: [take.layer("body")],
        provenance=provenance_for,            # what an up-to-date layer records
        run=run,                              # (take, config, progress) -> [written layers]
        summary=summary,                      # facts for the run summary, from its own layer/metrics
    )

Each `stages/<name>/__init__.py` exports one `STAGE`; `pipeline.app.stages.STAGES` lists them in
run order and the runner only chains them: it checks every stage's options before any runs
(`check`), skips a stage whose layers record the provenance it would record now, runs the others,
validates what they wrote, composes the root layer from every stage's `layers`, and merges their
`summary`. A stage never needs to know the runner, and a fifth stage needs no runner change.

The contract in full (all callables take the take's `Take` and the effective `Config`):

- `layers(take, config) -> [Path]`: the USD layers the stage writes for this take (empty when it
  has nothing to write, e.g. no rigs). The root layer sublayers them; later stages are stronger.
- `provenance(take, config) -> Provenance | None`: what its layers record when up to date (a
  `usd_out.stage.Provenance`: version, config sections, the hash of the inputs it reads). None
  means "cannot tell" and the stage re-runs: a doubt never skips a stage.
- `run(take, config, progress) -> [Path]`: do the work, write the layers atomically (validated
  before the rename), write its metrics section; return the layers written. `progress(done,
  total=None)` reports progress (it may be called or not). Bad input raises `InputError` with
  one line naming the file.
- `enabled(config) -> bool`: whether the config asks for the stage at all (no garment, no rigs).
- `check(config) -> None`: validate the stage's own options before any stage runs (an unknown
  garment fails in a second, not after a minute of solving); raises `InputError`.
- `summary(take, config) -> dict`: JSON-ready facts for the run summary, read from its own layer
  and metrics (only called when the stage is enabled and its layers exist). Its "warnings" (a
  list of one-line strings) make the run "degraded": the layers are valid, but a user should look
  (a body region without markers, markers left out, a high residual, long gaps).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

from .config import Config
from .take import Take

__all__ = ["Progress", "StageDef", "no_progress"]


class Progress(Protocol):
    """`progress(done, total=None)`: the stage's progress (frames, steps), shown as a bar."""

    def __call__(self, done: float, total: float | None = None) -> None: ...


def no_progress(done: float, total: float | None = None) -> None:
    """A progress callback that shows nothing."""


def _always(config: Config) -> bool:
    return True


def _no_check(config: Config) -> None:
    return None


def _no_summary(take: Take, config: Config) -> dict[str, Any]:
    return {}


@dataclass(frozen=True)
class StageDef:
    """One stage of the pipeline, as the runner sees it (see the module docstring).

    Attributes:
        name: the stage name (`--from` / `--only`, `pipeline STAGE`, the provenance's `stage`).
        needs: the stages whose layers it reads; they run before it.
        layers: `(take, config) -> [Path]`, the layers it writes.
        provenance: `(take, config) -> Provenance | None`, what its up-to-date layers record.
        run: `(take, config, progress) -> [Path]`, the work; returns the layers written.
        enabled: `(config) -> bool`, whether the config asks for it.
        check: `(config) -> None`, validates its options before any stage runs.
        summary: `(take, config) -> dict`, its facts for the run summary.
    """

    name: str
    layers: Callable[[Take, Config], list[Path]]
    provenance: Callable[[Take, Config], Any]
    run: Callable[[Take, Config, Progress], list[Path]]
    needs: tuple[str, ...] = ()
    enabled: Callable[[Config], bool] = _always
    check: Callable[[Config], None] = _no_check
    summary: Callable[[Take, Config], dict[str, Any]] = _no_summary

"""The package layers: imports only point down, USD only in usd_out, small modules.

    pipeline.core  <-  warp_kernels, usd_out  <-  stages  <-  pipeline.app

An AST walk over every module (imports inside functions count too: a lazy import is still a
dependency). A stage may import the stages it needs (`STAGE.needs`: solve reads takes through
ingest's reader) and no other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from testdata import REPO_ROOT

PACKAGES = ("pipeline", "stages", "usd_out", "warp_kernels")
MAX_MODULE_LINES = 700


def _layer(module: str) -> str:
    """The layer a module belongs to: core, warp_kernels, usd_out, stages.<name>, app, or top."""
    parts = module.split(".")
    if parts[0] == "pipeline":
        if len(parts) == 1:
            return "top"
        return {"core": "core", "app": "app", "__main__": "app"}.get(parts[1], "pipeline-other")
    if parts[0] == "stages":
        return f"stages.{parts[1]}" if len(parts) > 1 else "stages"
    return parts[0]


def _modules() -> list[tuple[str, Path]]:
    found = []
    for package in PACKAGES:
        for path in sorted((REPO_ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(REPO_ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found.append((".".join(parts), path))
    return found


def _imports(module: str, path: Path) -> set[str]:
    """Absolute names of everything `module` imports."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names.add(target)
            # `from pipeline.app import runner` imports the module pipeline.app.runner
            names.update(f"{target}.{alias.name}" for alias in node.names)
    return names


def _stage_needs() -> dict[str, set[str]]:
    from pipeline.app.stages import STAGES

    needs = {s.name: set(s.needs) for s in STAGES}
    changed = True
    while changed:  # transitive: simulate needs solve needs ingest
        changed = False
        for name, direct in needs.items():
            more = set().union(*(needs.get(n, set()) for n in direct)) - direct
            if more:
                direct |= more
                changed = True
    return needs


def _allowed(source: str, target: str, needs: dict[str, set[str]]) -> bool:
    if source == target or target == "top":
        return True
    if source == "core":
        return False
    if source in ("warp_kernels", "usd_out"):
        return target == "core"
    if source.startswith("stages"):
        if target in ("core", "warp_kernels", "usd_out"):
            return True
        return target.startswith("stages.") and target.split(".")[1] in needs.get(source.split(".")[-1], set())
    return source == "app"


def test_imports_only_point_down():
    needs = _stage_needs()
    ours = {m for m, _ in _modules()}
    wrong = []
    for module, path in _modules():
        source = _layer(module)
        assert source != "pipeline-other", f"{module}: every module of pipeline/ is in pipeline.core or pipeline.app"
        for name in _imports(module, path):
            if name.split(".")[0] not in PACKAGES:
                continue
            if name not in ours and name.rpartition(".")[0] in ours:
                name = name.rpartition(".")[0]  # `from pkg.mod import function`
            target = _layer(name)
            if not _allowed(source, target, needs):
                wrong.append(f"{module} ({source}) imports {name} ({target})")
    assert wrong == [], "\n".join(wrong)


def test_pxr_only_in_usd_out():
    users = sorted(m for m, p in _modules() if any(n.split(".")[0] == "pxr" for n in _imports(m, p)))
    assert users and all(m.startswith("usd_out") for m in users), users


def test_the_rule_sees_a_wrong_import(tmp_path):
    """The walk is not blind: an upward import in a core module is caught by `_allowed`."""
    path = tmp_path / "model.py"
    path.write_text("def f():\n    from usd_out.body import read_body_layer\n    from ...app import runner\n")
    found = {_layer(n) for n in _imports("pipeline.core.body.model", path) if n.split(".")[0] in PACKAGES}
    assert {"usd_out", "app"} <= found
    assert not any(_allowed("core", t, {}) for t in found - {"core"})


@pytest.mark.parametrize("module, path", _modules(), ids=[m for m, _ in _modules()])
def test_no_module_over_700_lines(module, path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_MODULE_LINES, f"{module}: {lines} lines; split it by job"

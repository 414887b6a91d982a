"""The package layering of the README (style.md): ``agents`` and ``envs`` are siblings that
never import each other, and nothing below them imports them; ``ttrl`` never imports the
``robot`` package; checked on the source by AST (including imports inside functions)."""

from __future__ import annotations

import ast
from pathlib import Path

import ttrl

ROOT = Path(ttrl.__file__).parent
# package -> ttrl packages it must not import.
FORBIDDEN = {
    "envs": {"agents", "training"},
    "agents": {"envs", "training"},
    "planning": {"agents", "envs", "training"},
    "kinematics": {"agents", "envs", "training", "planning", "physics"},
    "physics": {"agents", "envs", "training", "planning", "kinematics"},
}


def _imports(path: Path) -> set[str]:
    """The ``ttrl.<package>`` names ``path`` imports."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "ttrl" and len(parts) > 1:
                out.add(parts[1])
    return out


def test_no_import_runs_against_the_layering() -> None:
    bad = []
    for package, forbidden in FORBIDDEN.items():
        files = sorted((ROOT / package).rglob("*.py"))
        assert files, package
        for path in files:
            hit = _imports(path) & forbidden
            if hit:
                bad.append(f"{path.relative_to(ROOT)} imports {sorted(hit)}")
    assert not bad, bad


def _top_level(path: Path) -> set[str]:
    """The top-level package names ``path`` imports (absolute imports)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def test_ttrl_never_imports_robot() -> None:
    # robot/ deploys ttrl on hardware; ttrl stays free of it (style.md).
    bad = [str(p.relative_to(ROOT)) for p in sorted(ROOT.rglob("*.py")) if "robot" in _top_level(p)]
    assert not bad, bad


def test_the_scan_sees_imports(tmp_path: Path) -> None:
    # The checker itself: function-level imports are found.
    src = "def f():\n    from ttrl.agents.hit_point import select_hit_point\n    import ttrl.envs\n"
    probe = tmp_path / "probe.py"
    probe.write_text(src)
    assert _imports(probe) == {"agents", "envs"}
    probe.write_text("def f():\n    from robot.supervisor import SafetySupervisor\n")
    assert "robot" in _top_level(probe)

"""The package layering of the README (style.md): each ``ttrl`` package imports only the
floors below its own, so siblings (``agents`` and ``envs``; ``physics`` and ``kinematics``;
``planning`` and ``vision``; the ground floor's ``frames``, ``config``, ``numerics``) never
import each other and the ground floor imports no other ``ttrl`` package; ``ttrl`` never
imports the ``robot`` package; checked on the source by AST (including imports inside
functions)."""

from __future__ import annotations

import ast
from pathlib import Path

import ttrl

ROOT = Path(ttrl.__file__).parent
# The floors of the pipeline, ground floor first (style.md, ttrl/__init__.py).
LAYERS = [
    {"frames", "config", "numerics"},
    {"physics", "kinematics"},
    {"planning", "vision"},
    {"agents", "envs"},
    {"training"},
]
# package -> ttrl packages it must not import: its own floor's others and every floor above.
FORBIDDEN = {
    package: set().union(*LAYERS[i:]) - {package}
    for i, floor in enumerate(LAYERS)
    for package in floor
}


def _files(package: str) -> list[Path]:
    """The source files of ``ttrl.<package>`` (a sub-package or a module)."""
    module = ROOT / f"{package}.py"
    return [module] if module.is_file() else sorted((ROOT / package).rglob("*.py"))


def _violations(root: Path = ROOT) -> list[str]:
    bad = []
    for package, forbidden in FORBIDDEN.items():
        files = _files(package) if root == ROOT else sorted((root / package).rglob("*.py"))
        for path in files:
            hit = _imports(path) & forbidden
            if hit:
                bad.append(f"{path.relative_to(root)} imports {sorted(hit)}")
    return bad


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


def test_every_package_is_on_a_floor() -> None:
    # A new package must be placed on a floor, else the check below would not see it.
    modules = {p.stem for p in ROOT.glob("*.py")} - {"__init__"}
    packages = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()}
    assert modules | packages == set().union(*LAYERS)
    for package in FORBIDDEN:
        assert _files(package), package


def test_no_import_runs_against_the_layering() -> None:
    bad = _violations()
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


def test_the_check_refuses_a_ground_floor_import_upwards(tmp_path: Path) -> None:
    # What ttrl/config/store.py once did (a registry importing every stage), and a sibling
    # import on the second floor: both are reported; an import down is not.
    (tmp_path / "config").mkdir()
    (tmp_path / "config" / "store.py").write_text(
        "def register():\n    from ttrl.training.trainer import TrainSettings\n"
        "    from ttrl.envs.config import EnvConfig\n"
    )
    (tmp_path / "physics").mkdir()
    (tmp_path / "physics" / "a.py").write_text("from ttrl.kinematics import Arm\n")
    (tmp_path / "planning").mkdir()
    (tmp_path / "planning" / "b.py").write_text("import ttrl.kinematics\nfrom ttrl import frames\n")
    assert _violations(tmp_path) == [
        "config/store.py imports ['envs', 'training']",
        "physics/a.py imports ['kinematics']",
    ]

"""Bad commands a new user types: one ``error:`` line naming the key or path, exit code 2,
nothing written (``prepare_argv`` runs before Hydra creates anything)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
from _entry import SMOKE, run_in_process

from ttrl.training.cli import EXIT_USAGE, prepare_argv


def _error(capsys: pytest.CaptureFixture[str], kind: str, args: list[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        prepare_argv(kind, [f"{kind}.py", *args])
    assert exc.value.code == EXIT_USAGE
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    return lines[0]


@pytest.fixture
def cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _read_only_dir(tmp_path: Path) -> Path:
    """A folder this process cannot write: a chmod 555 folder, or for root (whom file modes
    do not stop) a folder on sysfs, where nobody can create files."""
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    for candidate in (ro, Path("/sys")):
        try:
            fd, probe = tempfile.mkstemp(dir=candidate)
        except OSError:
            return candidate
        os.close(fd)
        os.unlink(probe)
    pytest.skip("no read-only folder available on this machine")


def test_bad_values_name_their_key(cwd: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _error(capsys, "train", ["seed=abc"]) == "error: seed: expected an int, got 'abc'"
    assert _error(capsys, "train", ["seed=1.5"]) == "error: seed: expected an int, got 1.5"
    line = _error(capsys, "train", ["+foo=1"])
    assert line.startswith("error: unknown config key 'foo'") and "seed" in line
    assert "batch" in _error(capsys, "evaluate", ["batch=2.5"])
    assert "seed" in _error(capsys, "evaluate", ["seed=x"])
    assert "train.checkpoint_minutes" in _error(capsys, "train", ["train.checkpoint_minutes=0"])
    assert list(cwd.iterdir()) == []


def test_good_commands_pass(cwd: Path) -> None:
    # An experiment file may add to the config: its keys are not "unknown".
    argv = ["train.py", "+experiment=hybrid_rl_300", "seed=3"]
    assert prepare_argv("train", argv) == argv
    assert list(cwd.iterdir()) == []


def test_a_sweep_checks_every_job_first(cwd: Path, capsys: pytest.CaptureFixture[str]) -> None:
    line = _error(capsys, "train", ["-m", "agent=hybrid_rl,pure_rl", "seed=0,1.5"])
    # The basic sweeper's job order: the last override varies fastest (job 1 is the bad one).
    assert line == (
        "error: sweep job 1 of 4 (agent=hybrid_rl seed=1.5): seed: expected an int, got 1.5"
    )
    line = _error(capsys, "train", ["-m", "seed=range(2)", "train.episodes=100,45"])
    assert line.startswith("error: sweep job 1 of 4 (seed=0 train.episodes=45): train.episodes")
    argv = ["train.py", "-m", "agent=hybrid_rl,pure_rl", "seed=range(3)"]
    assert prepare_argv("train", argv) == argv
    assert list(cwd.iterdir()) == []


def test_read_only_output_folder(
    cwd: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ro = _read_only_dir(tmp_path)
    line = _error(capsys, "train", [f"hydra.run.dir={ro}/run"])
    assert line.startswith(f"error: output folder {ro}/run is not writable")
    line = _error(capsys, "train", ["-m", "seed=0,1", f"hydra.sweep.dir={ro}/sweep"])
    assert f"{ro}/sweep" in line
    line = _error(capsys, "evaluate", ["agent=model_based", f"out={ro}/mb.json"])
    assert line.startswith(f"error: output folder {ro} is not writable")
    os.chdir(ro)  # the default folders (outputs/...) are relative to the working directory
    assert "outputs/evaluate" in _error(capsys, "evaluate", ["agent=model_based"])
    assert "outputs/train" in _error(capsys, "train", [])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ro"]


def test_the_script_exits_2_and_writes_nothing(tmp_path: Path) -> None:
    """The same checks through ``experiments/train.py`` itself, with a sweep (run in this
    process; the script's own process: the shared trained_run of conftest.py)."""
    proc = run_in_process("train", ["-m", *SMOKE, "seed=0,abc"], tmp_path)
    assert proc.returncode == 2, proc.stderr[-1500:]
    assert "Traceback" not in proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and "seed=abc" in errors[0] and "seed: expected an int" in errors[0]
    assert list(tmp_path.iterdir()) == []

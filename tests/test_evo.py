"""evo on a replay's outputs, as the README shows it: ``evo_traj bag2`` reads the per-robot
``nav_msgs/msg/Odometry`` of ``results.mcap`` and ``evo_ape`` compares the TUM trajectories with the truth
``waterline eval`` writes."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from onboard_usv.outputs import read_tum
from tools.cli import app


def _evo(tool: str, *args: str, cwd: Path) -> str:
    exe = shutil.which(tool)
    assert exe is not None, f"{tool} is not installed (the test extra carries evo)"
    done = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def test_evo_reads_the_odometry_and_scores_the_trajectories(short_mission: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    runner = CliRunner()
    assert runner.invoke(app, ["replay", str(short_mission), "--out", str(out)]).exit_code == 0
    assert runner.invoke(app, ["eval", str(out), str(short_mission)]).exit_code == 0
    _evo("evo_traj", "bag2", str(out / "results.mcap"), "/usv/odom", "--save_as_tum", cwd=tmp_path)
    from_bag = read_tum(tmp_path / "usv_odom.tum")
    ours = read_tum(out / "trajectories" / "usv.tum")
    assert len(from_bag.stamp) == len(ours.stamp)
    np.testing.assert_allclose(from_bag.xy, ours.xy, atol=1e-6)
    # a 4 s mission has too few keyframes for a Umeyama fit (--align): align the first poses instead
    truth, estimate = str(out / "truth" / "usv.tum"), str(out / "trajectories" / "usv.tum")
    ape = _evo("evo_ape", "tum", truth, estimate, "--align_origin", cwd=tmp_path)
    rmse = float(next(line.split()[1] for line in ape.splitlines() if line.strip().startswith("rmse")))
    assert 0.0 <= rmse < 0.5

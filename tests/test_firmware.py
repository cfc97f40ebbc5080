"""The servo controller's Arduino sketch, compiled on the host against a small shim
of the Arduino API (tests/firmware_shim) and driven through its line protocol."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from thermal_odometry_cli.rig.servo import Status, format_line, parse_line
from thermal_odometry_cli.rig.sweep import PHASE_CODES, SweepPlan, command

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(shutil.which("g++") is None, reason="needs g++ to build the sketch")


@pytest.fixture(scope="module")
def firmware(tmp_path_factory: pytest.TempPathFactory) -> Path:
    exe = tmp_path_factory.mktemp("fw") / "todo_servo"
    shim = REPO / "tests/firmware_shim"
    subprocess.run(
        [
            "g++",
            "-std=c++17",
            "-Wall",
            "-Werror",
            "-I",
            str(shim),
            "-o",
            str(exe),
            str(shim / "main.cpp"),
        ],
        check=True,
        capture_output=True,
    )
    return exe


def drive(exe: Path, script: list[tuple[int, str]]) -> tuple[list[str], list[Status]]:
    """Run the sketch: at each (ms, command) send the command; return replies and statuses."""
    lines = [f"{ms} {format_line(cmd).decode().strip() if cmd else ''}" for ms, cmd in script]
    out = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True)
    bodies = [parse_line(raw) for raw in out.stdout.splitlines()]
    return [b for b in bodies if not b.startswith("S ")], [
        Status.parse(b) for b in bodies if b.startswith("S ")
    ]


def test_handshake_plan_and_run(firmware: Path) -> None:
    replies, status = drive(
        firmware,
        [(100, "HELLO"), (200, "LIMITS 0 180 1500"), (300, "PLAN 100 2"), (400, "RUN"), (6000, "")],
    )
    assert replies == [
        "TODO-SERVO 1 fw=1.1.0 range=180 max=350",
        "OK LIMITS",
        "OK PLAN 1",
        "OK RUN 320",  # received at 300: the run starts with the next pulse
    ]
    assert all(
        b - a == 20
        for a, b in zip([s.ms for s in status], [s.ms for s in status][1:], strict=False)
    )
    cruise = {(s.pass_no, s.speed_dps) for s in status if s.phase == "C"}
    assert cruise == {(0, 100.0), (1, -100.0)}
    assert status[-1].phase == "I" and status[-1].angle_deg == 0.0  # both passes done, back at 0
    assert all(0.0 <= s.angle_deg <= 180.0 for s in status)
    first_motion = next(s for s in status if s.phase != "I")
    assert first_motion.ms - 320 == 500  # it rests 0.5 s first, as SweepPlan does


def test_home_while_moving_away_brakes_and_goes_home(firmware: Path) -> None:
    _, status = drive(
        firmware,
        [(100, "LIMITS 0 180 1500"), (200, "PLAN 100 2"), (300, "RUN"), (1500, "HOME"), (9000, "")],
    )
    after = [s for s in status if s.ms > 1500]
    assert after[-1].phase == "I" and after[-1].angle_deg == 0.0
    assert max(s.angle_deg for s in after) < 180.0


def test_stop_near_a_limit_comes_to_rest_inside_it(firmware: Path) -> None:
    # At 200 deg/s the stopping distance is 13 deg: STOP 10 deg before the top.
    _, probe = drive(firmware, [(100, "PLAN 200 1"), (200, "RUN"), (3000, "")])
    t_stop = next(s.ms for s in probe if s.angle_deg >= 170.0)
    _, status = drive(firmware, [(100, "PLAN 200 1"), (200, "RUN"), (t_stop, "STOP"), (5000, "")])
    assert status[-1].phase == "I" and status[-1].speed_dps == 0.0
    assert all(0.0 <= s.angle_deg <= 180.0 for s in status)


def test_errors(firmware: Path) -> None:
    out = subprocess.run(
        [str(firmware)],
        input="100 HELLO*00\n200 " + format_line("RUN").decode(),
        capture_output=True,
        text=True,
    ).stdout
    bodies = [parse_line(raw) for raw in out.splitlines() if not raw.startswith("S ")]
    assert bodies == ["ERR checksum", "ERR nothing planned"]


def plan_parity(status: list[Status], run_ms: int, plan: SweepPlan) -> tuple[float, float]:
    """The largest angle (deg) and speed (deg/s) difference between the status lines
    after RUN and the exact trapezoid of ``plan``, phases and passes checked equal."""
    after = [s for s in status if s.ms > run_ms]  # the line at run_ms went out before RUN
    t = np.array([(s.ms - run_ms) / 1000 for s in after])
    c = command(plan, t)
    assert [s.phase for s in after] == [PHASE_CODES[int(p)] for p in c.phase]
    assert [s.pass_no for s in after] == c.pass_no.tolist()
    angle = np.abs(np.array([s.angle_deg for s in after]) - c.angle_deg).max()
    speed = np.abs(np.array([s.speed_dps for s in after]) - c.speed_dps).max()
    return float(angle), float(speed)


def test_a_planned_run_is_sweepplans_exact_trapezoid(firmware: Path) -> None:
    steps = ((20.0, 2), (110.0, 3), (200.0, 2))
    script = [(100, "LIMITS 10 170 1500")] + [
        (110 + i, f"PLAN {v:g} {n}") for i, (v, n) in enumerate(steps)
    ]
    plan = SweepPlan(tuple(v for v, _ in steps), limits_deg=(10, 170), explicit_steps=steps)
    script += [(200, "RUN"), (200 + round(plan.duration_s * 1000) + 500, "")]
    replies, status = drive(firmware, script)
    run_ms = int(replies[-1].split()[-1])
    angle, speed = plan_parity(status, run_ms, plan)
    assert angle < 0.01 and speed < 0.02, (angle, speed)  # the status line's own rounding
    assert status[-1].phase == "I" and status[-1].angle_deg == 170.0  # 7 passes: ends at the top

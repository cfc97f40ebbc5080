"""Run every ``todo`` command against read-only folders, in this process.

Started by ``tests/test_errors.py`` inside a mount namespace where the folders
are bind-mounted read-only (so even root gets EROFS), or after ``chmod a-w``
when not root. Prints one JSON line per command: its argv, exit code, output,
and the exception that escaped the CLI (None unless a traceback would have been
printed).

Usage: python tests/readonly_driver.py DATASET RO_DIR WRITABLE_DIR
"""

from __future__ import annotations

import json
import sys
import traceback

from click.testing import CliRunner

from thermal_odometry_cli.cli import cli


def commands(ds: str, ro: str, rw: str) -> list[list[str]]:
    return [
        ["info", "--data", ds],
        ["validate", "--data", ds],
        ["repair", "--data", ds],
        ["split", "--data", ds],
        ["simulate", "--preset", "tiny", "--data", f"{ro}/new", "-q"],
        ["simulate", "--preset", "tiny", "--data", ds, "-q"],
        ["train", "--data", ds, "--runs", f"{ro}/runs-new", "--fold", "1", "--epochs", "1"],
        ["train", "--data", ds, "--runs", f"{rw}/runs", "--fold", "1", "--epochs", "1", "-q"],
        ["eval", "--data", ds, "--fold", "1", "--runs", f"{ro}/runs"],
        ["eval", "--data", ds, "--fold", "1", "--runs", f"{rw}/runs", "--plots", f"{ro}/plots"],
        ["baseline", "--data", ds, "--fold", "1"],
        ["view", "garden-01", "--data", ds, "--out", f"{ro}/x.gif"],
        ["view", "garden-01", "--data", ds, "--out", f"{rw}/nodir/x.gif"],
        ["release", "init", "--data", ds, "--config", f"{ro}/release.toml"],
        ["release", "--data", ds, "--config", f"{ro}/release.toml", "--out", f"{ro}/dist"],
        ["rig", "firmware", "--out", f"{ro}/firmware"],
        ["rig", "capture", "--camera", f"{rw}/no-camera", "--out", f"{ro}/capture.parquet"],
        [
            "record",
            "--env",
            "garden",
            "--data",
            ds,
            "--camera",
            f"{rw}/no-camera",
            "--servo",
            f"{rw}/no-servo",
            "--frames",
            "480",
        ],
        ["sweep", "--data", ds, "--runs", f"{ro}/runs-new", "--nf", "3", "--nr", "1", "-q"],
        ["demo", "--data", f"{ro}/demo", "--runs", f"{ro}/runs-new", "-q"],
    ]


def main(ds: str, ro: str, rw: str) -> None:
    runner = CliRunner()
    for argv in commands(ds, ro, rw):
        r = runner.invoke(cli, argv)
        escaped = None
        if r.exception is not None and not isinstance(r.exception, SystemExit):
            escaped = "".join(traceback.format_exception(r.exception))
        out = {"argv": argv, "exit_code": r.exit_code, "output": r.output, "escaped": escaped}
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:4])

"""``python -m thermal_odometry_cli`` runs the ``todo`` command line."""

from thermal_odometry_cli.cli import main

if __name__ == "__main__":
    main()

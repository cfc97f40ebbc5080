"""todo: thermal odometry toolkit.

Record, simulate, check, learn from and release datasets of an ultra-low
resolution (24x32) MLX90640 thermal camera rotated by a servo.

The library never prints and never configures logging; it only installs a
``NullHandler``. The ``todo`` command line (``thermal_odometry_cli.cli``)
configures logging from ``--quiet``/``--verbose``.
"""

import logging

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = ["__version__"]

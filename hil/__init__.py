"""Hardware-in-the-loop: the link conformance checks and the scenarios.

Runs against the emulator by default, against a real robot when given a port:
``pytest hil --khepera-port /dev/ttyUSB0`` (add ``--allow-motion`` for the
checks that move the robot a few centimetres), or, for a technician at the
robot, ``python -m hil.check_link /dev/ttyUSB0``.
"""

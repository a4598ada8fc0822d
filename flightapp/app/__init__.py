"""The onboard flight app: one asyncio process per drone (``flightapp --id N``).

Pure parts (no I/O): :mod:`~flightapp.app.gains` (the policy under a time budget) and
:mod:`~flightapp.app.controller` (one drone's 100 Hz formation step). The rest wires them
to MAVSDK, Zenoh and the flight log.
"""

"""The pure control core: numpy only, no I/O, vectorised over drones.

Every function here takes arrays of shape (N, 3) (one row per drone) unless its
docstring says otherwise, so one call steps the whole formation. Nothing in this
package imports asyncio, zenoh, pymavlink, mavsdk or torch.
"""

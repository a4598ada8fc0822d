"""Peer-to-peer neighbour exchange over Zenoh (key expressions, payloads, NeighbourLink).

Empty until issue 5; the control core already defines what a neighbour message must
carry: ``flightapp.control.loops.NeighbourStates``.
"""

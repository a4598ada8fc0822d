"""``flightapp-rehearse``: a whole swarm mission on one machine, every part its own process."""

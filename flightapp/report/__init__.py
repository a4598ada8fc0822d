"""Post-flight report of one swarm flight (``flightapp-report LOGDIR``).

``logs`` reads a log folder (``drone<N>.mcap`` from the app, optional ``truth<N>.mcap`` from
the mock autopilot) into arrays; ``metrics`` scores it (docs/equations.md §12, paper
Table 6, through :mod:`flightapp.sim.metrics`) and summarises each drone's health;
``figures`` draws the counterparts of the paper's Fig. 15–18; ``markdown`` writes
``report.md``; ``cli`` is the command. ``results`` is the other report: the paper's tables
and figures from the offline simulator and the trained policies (``make results``,
``docs/results.md``).
"""

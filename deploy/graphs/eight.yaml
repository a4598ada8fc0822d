# The eight-drone mission (issue 15's end-to-end verdict, bench/bench_swarm_clock.py):
# p1's star twice, hubs 1 and 5 each pinned to the leader and linked to the other,
# leaves 2-4 and 6-8, evenly on p1's 1.3 m circle turning at 0.2 Hz, alternately 0.5 m
# above and below the leader. Fly it with p1's scenario: flightapp.rehearse.verdict --graph.
name: eight
drone_ids: [1, 2, 3, 4, 5, 6, 7, 8]
adjacency:
- [0, 1, 1, 1, 1, 0, 0, 0]
- [1, 0, 0, 0, 0, 0, 0, 0]
- [1, 0, 0, 0, 0, 0, 0, 0]
- [1, 0, 0, 0, 0, 0, 0, 0]
- [1, 0, 0, 0, 0, 1, 1, 1]
- [0, 0, 0, 0, 1, 0, 0, 0]
- [0, 0, 0, 0, 1, 0, 0, 0]
- [0, 0, 0, 0, 1, 0, 0, 0]
leader_links: [1, 0, 0, 0, 1, 0, 0, 0]
formation:
  leader: {x: 0.0, y: 0.2, z: 1.5}
  offsets:
  - x:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 90.0}
    y:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 0.0}
    z: 0.5
  - x:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 135.0}
    y:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 45.0}
    z: -0.5
  - x:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 180.0}
    y:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 90.0}
    z: 0.5
  - x:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 225.0}
    y:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 135.0}
    z: -0.5
  - x:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 270.0}
    y:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 180.0}
    z: 0.5
  - x:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 315.0}
    y:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 225.0}
    z: -0.5
  - x:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 360.0}
    y:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 270.0}
    z: 0.5
  - x:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 405.0}
    y:
      sines:
      - {amp: 1.3, freq_hz: 0.2, phase_deg: 315.0}
    z: -0.5

# Experiment group 1 (paper eq. 52 and the offsets after it): star around drone 1.
name: p1
drone_ids: [1, 2, 3, 4]
adjacency:
  - [0, 1, 1, 1]
  - [1, 0, 0, 0]
  - [1, 0, 0, 0]
  - [1, 0, 0, 0]
leader_links: [1, 0, 0, 0]
formation:
  leader: {x: 0.0, y: 0.2, z: 1.5}
  # 1.3 m radius rotating at 0.4π rad/s; drones 1 and 3 bob 0.3 sin(0.2πt) + 0.5, 2 and 4 sit 0.5 m lower.
  offsets:
    - x: {sines: [{amp: 1.3, freq_hz: 0.2, phase_deg: 90}]}
      y: {sines: [{amp: 1.3, freq_hz: 0.2, phase_deg: 0}]}
      z: {offset: 0.5, sines: [{amp: 0.3, freq_hz: 0.1, phase_deg: 0}]}
    - x: {sines: [{amp: -1.3, freq_hz: 0.2, phase_deg: 0}]}
      y: {sines: [{amp: 1.3, freq_hz: 0.2, phase_deg: 90}]}
      z: -0.5
    - x: {sines: [{amp: -1.3, freq_hz: 0.2, phase_deg: 90}]}
      y: {sines: [{amp: -1.3, freq_hz: 0.2, phase_deg: 0}]}
      z: {offset: 0.5, sines: [{amp: 0.3, freq_hz: 0.1, phase_deg: 0}]}
    - x: {sines: [{amp: 1.3, freq_hz: 0.2, phase_deg: 0}]}
      y: {sines: [{amp: -1.3, freq_hz: 0.2, phase_deg: 90}]}
      z: -0.5

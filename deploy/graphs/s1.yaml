# Simulation group 1 (paper eqs. 46–48): star around drone 1, which hears the leader.
name: s1
drone_ids: [1, 2, 3, 4, 5, 6]
adjacency:
  - [0, 1, 1, 1, 1, 1]
  - [1, 0, 0, 0, 0, 0]
  - [1, 0, 0, 0, 0, 0]
  - [1, 0, 0, 0, 0, 0]
  - [1, 0, 0, 0, 0, 0]
  - [1, 0, 0, 0, 0, 0]
leader_links: [1, 0, 0, 0, 0, 0]
formation:
  # η_d: x = 5 sin(0.2πt) + 2, y = 5 cos(0.2πt) + 3, z = sin(0.4πt) + 2
  leader:
    x: {offset: 2.0, sines: [{amp: 5.0, freq_hz: 0.1, phase_deg: 0}]}
    y: {offset: 3.0, sines: [{amp: 5.0, freq_hz: 0.1, phase_deg: 90}]}
    z: {offset: 2.0, sines: [{amp: 1.0, freq_hz: 0.2, phase_deg: 0}]}
  # v_i: x = 2 sin(0.2πt + π/2 + (i−1)π/3), y = 2 sin(0.2πt + (i−1)π/3), z = 0
  offsets:
    - {x: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 90}]},  y: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 0}]},   z: 0.0}
    - {x: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 150}]}, y: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 60}]},  z: 0.0}
    - {x: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 210}]}, y: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 120}]}, z: 0.0}
    - {x: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 270}]}, y: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 180}]}, z: 0.0}
    - {x: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 330}]}, y: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 240}]}, z: 0.0}
    - {x: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 390}]}, y: {sines: [{amp: 2.0, freq_hz: 0.1, phase_deg: 300}]}, z: 0.0}

# Simulation group 2 (paper eqs. 49–51): 1–2–3–4–5–6 with the extra edge 1–4; drone 1 hears the leader.
name: s2
drone_ids: [1, 2, 3, 4, 5, 6]
adjacency:
  - [0, 1, 0, 1, 0, 0]
  - [1, 0, 1, 0, 0, 0]
  - [0, 1, 0, 1, 0, 0]
  - [1, 0, 1, 0, 1, 0]
  - [0, 0, 0, 1, 0, 1]
  - [0, 0, 0, 0, 1, 0]
leader_links: [1, 0, 0, 0, 0, 0]
formation:
  # η_d: x = 5 cos(0.2πt) + 2, y = 5 sin(0.4πt) + 3, z = sin(0.4πt) + 2
  leader:
    x: {offset: 2.0, sines: [{amp: 5.0, freq_hz: 0.1, phase_deg: 90}]}
    y: {offset: 3.0, sines: [{amp: 5.0, freq_hz: 0.2, phase_deg: 0}]}
    z: {offset: 2.0, sines: [{amp: 1.0, freq_hz: 0.2, phase_deg: 0}]}
  # Hexagon, r_v = 2 m, θ0 = 60° (eq. 51): 2 sin 60° = 1.7320508, 2 cos 60° = 1.0
  offsets:
    - {x: 2.0,        y: 0.0,  z: 0.0}
    - {x: 1.7320508,  y: 1.0,  z: 0.0}
    - {x: -1.7320508, y: 1.0,  z: 0.0}
    - {x: -2.0,       y: 0.0,  z: 0.0}
    - {x: -1.7320508, y: -1.0, z: 0.0}
    - {x: 1.7320508,  y: -1.0, z: 0.0}

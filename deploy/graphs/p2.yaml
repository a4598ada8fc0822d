# Experiment group 2 (paper eqs. 53–55): chain 3–2–1–4; drone 1 hears the leader.
# Erratum: the paper prints the leader matrix B as a second D_p2 and L = D − B; read B = diag(1,0,0,0), L = D − A.
name: p2
drone_ids: [1, 2, 3, 4]
adjacency:
  - [0, 1, 0, 1]
  - [1, 0, 1, 0]
  - [0, 1, 0, 0]
  - [1, 0, 0, 0]
leader_links: [1, 0, 0, 0]
formation:
  # η_d: x = cos(0.4πt), y = sin(0.8πt) + 0.2, z = 1.5
  leader:
    x: {sines: [{amp: 1.0, freq_hz: 0.2, phase_deg: 90}]}
    y: {offset: 0.2, sines: [{amp: 1.0, freq_hz: 0.4, phase_deg: 0}]}
    z: 1.5
  offsets:
    - {x: 0.5,  y: 0.0,  z: {offset: 0.5, sines: [{amp: 0.3, freq_hz: 0.1, phase_deg: 0}]}}
    - {x: 0.0,  y: 0.8,  z: -0.5}
    - {x: -0.5, y: 0.0,  z: {offset: 0.5, sines: [{amp: 0.3, freq_hz: 0.1, phase_deg: 0}]}}
    - {x: 0.0,  y: -0.8, z: -0.5}

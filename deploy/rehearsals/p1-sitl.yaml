# p1 with the HIL wire in the loop: the world as PX4's simulator (mock-px4 --hil-sitl), each
# drone's firmware a process of its own on that wire (the mock firmware standing in for PX4
# SITL, mock-px4 --sim tcp://), all on the swarm clock. To fly your own PX4 SITL instead, see
# p1-px4-sitl.yaml and docs/hil.md. Schema: deploy/README.md ("Rehearsals").
name: p1-sitl
graph: ../graphs/p1.yaml
scenario: ../scenarios/p1.yaml
geofence: ../geofence.yaml
swarm: rehearsal
duration_s: 40.0
seed: 0
attitude_law: fntsmc
policy: false                         # constant gains; true: a gain policy (policies: FOLDER, else deploy/policies/formation)
gains: default                        # the app's: on p1's scenario the formation CMA-ES constants (first end to end); scenario: the scenario's; or a CMA-ES file
mocap: {rate_hz: 200, noise_mm: 1.0, latency_ms: 6.0, jitter_ms: 2.0, dropout: 0.0}
autopilot: px4-sitl                   # mock | px4-sitl | hitl; per drone: autopilots

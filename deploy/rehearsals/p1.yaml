# The README's main job (make demo): experiment group 1 rehearsed on this machine.
# One mock-px4 world of four vehicles (with the mocap emulator) and four flight apps,
# each its own OS process, on loopback. Schema: deploy/README.md ("Rehearsals").
name: p1
graph: ../graphs/p1.yaml
scenario: ../scenarios/p1.yaml       # gains, airframe and the mocks' disturbances
geofence: ../geofence.yaml
swarm: rehearsal
duration_s: 40.0                      # formation flight, after START
seed: 0
attitude_law: fntsmc                  # the mocks' inner loop: fntsmc | pid
policy: false                         # constant gains; true: a gain policy (policies: FOLDER, else deploy/policies/formation)
gains: default                        # the app's: on p1's scenario the formation CMA-ES constants (first end to end); scenario: the scenario's; or a CMA-ES file
mocap: {rate_hz: 200, noise_mm: 1.0, latency_ms: 6.0, jitter_ms: 2.0, dropout: 0.0}
faults: []                            # e.g. {kind: mocap_blackout, drone: 2, at_s: 10, duration_s: 1}

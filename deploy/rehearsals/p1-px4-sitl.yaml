# p1 flown by your own PX4 SITL firmware against this project's world: start four PX4 SITL
# instances (docs/hil.md, section 1) once `flightapp-rehearse p1-px4-sitl` says the world
# waits for them; instance i connects to TCP 4560 + i, and drone i + 1's flight app listens on
# UDP 14540 + i. PX4 does not join the swarm clock: this runs in real time.
name: p1-px4-sitl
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
time: realtime
start_timeout_s: 300.0                # time to start the PX4 instances and take off
total_timeout_s: 600.0
autopilots:
  1: {kind: px4-sitl, firmware: px4}
  2: {kind: px4-sitl, firmware: px4}
  3: {kind: px4-sitl, firmware: px4}
  4: {kind: px4-sitl, firmware: px4}

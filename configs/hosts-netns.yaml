# The hosts of tests/e2e/test_multihost.py and of the README's namespace recipe: a ground PC and
# two companion computers on the swarm's network (10.77.0.0/24), the companions and the
# emulated vehicles on a second network (10.78.0.0/24, the autopilots' links).
ground: {address: 10.77.0.1}            # swarmctl router on tcp/10.77.0.1:7447, the GCS
companions:
  - {name: comp-a, address: 10.77.0.11, agents: [1, 2, 3, 4], vehicle_address: 10.78.0.11,
     autopilot_address: 10.78.0.2}
  - {name: comp-b, address: 10.77.0.12, agents: [5, 6, 7, 8], vehicle_address: 10.78.0.12,
     autopilot_address: 10.78.0.2}
emulator: {address: 10.78.0.2}          # a `vehicles` bundle: the emulator's config

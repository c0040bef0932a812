# The demo swarm: the paper's 8-agent formation (K route) flown by 8 emulated quadcopters.
# Scale 4 m per p* unit: the shape is 16 m x 8 m (RMS radius 6 m); speeds stay under 3 m/s.
name: demo8
formation: paper8.yaml          # relative to this file
scale: 4.0                      # metres per p* unit (informational: the law is scale-free)
kappa: 1.0                      # overall speed of every mode; phases scale with `rate`/`omega`
mission: missions/demo.yaml
vehicles:
  flavour: ardupilot
  altitude: 4.0                 # m above home
  altitude_step: 0.0            # m per agent id (altitude layers)
  speed_limit: 3.0              # m/s, applied by every agent (clips are counted)
  geofence_radius: 120.0        # m around the origin
  scatter: {radius: 3.0, min_separation: 3.0, seed: 8, around_shape: true}
control:
  rate_hz: 50
  h: 1.5                        # the design recommends 14.6 (for aff2 at kappa 1). The K route
                                # has negative gains k_i: with per-agent speed clipping a high h
                                # can wind up into a runaway (1-3 of 30 seeded starts at h = 6 in
                                # the offline RK4 check, 0 of 40 at h = 1.5 with a 3 m scatter);
                                # h = 1.5 still converges in ~10 s and keeps every demo mode
                                # stable (the GCS checks: h > h_critical of each mode)
  stale_after: 0.5
  status_hz: 2
  activation_margin: 0.3
bus:
  mode: peer                    # agents are peers with the GCS as hub (a free 127.0.0.1 port)

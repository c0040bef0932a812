# The demo mission (about 90 s of flight): acquire the shape, then the paper's three behaviours.
name: demo
on_agent_lost: hold             # a lost agent freezes the swarm in place (zero velocity)
on_timeout: continue
phases:
  - action: takeoff
    timeout: 60
  - name: form                  # pure formation control: converge to an affine image of p*
    mode: form
    until: {converged: 0.02}
    timeout: 30
  - name: consensus             # shaped consensus (kappa_s = kappa_r = -rate): spiral inwards
    mode: consensus
    params: {rate: 0.08}
    until: {elapsed: 12}
  - name: escort                # rotation about agent 2 (it stops, the others orbit it)
    mode: escort
    params: {agent: 2, omega: 0.2}
    until: {elapsed: 14}
  - name: coverage              # expanding spiral, stopped by a size limit
    mode: coverage
    params: {rate: 0.08}
    until: {size_at_least: 9.0}
    timeout: 25
  - name: hold
    action: hold
    until: {elapsed: 4}
  - action: land

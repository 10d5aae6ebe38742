# expect: :7 figures.0.conditions.0: 'bsae' is not a condition; did you mean 'base'
name: bad
output_dir: /tmp/asa_bad_out
conditions:
  - {name: base, spec: ../../../examples/coin_gatherer_base.yaml}
figures:
  - {name: f, conditions: [bsae]}

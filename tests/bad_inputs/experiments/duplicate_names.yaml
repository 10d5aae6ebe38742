# expect: :6 conditions.1.name: 'base' is used twice
name: bad
output_dir: /tmp/asa_bad_out
conditions:
  - {name: base, spec: ../../../examples/coin_gatherer_base.yaml}
  - {name: base, spec: ../../../examples/coin_gatherer_base.yaml}

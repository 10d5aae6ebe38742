# expect: :4 order: Input should be 'condition' or 'seed'
name: bad
output_dir: /tmp/asa_bad_out
order: random
conditions:
  - {name: base, spec: ../../../examples/coin_gatherer_base.yaml}

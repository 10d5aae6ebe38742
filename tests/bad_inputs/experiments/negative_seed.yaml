# expect: :4 seeds.1: Input should be greater than or equal to 0
name: bad
output_dir: /tmp/asa_bad_out
seeds: [0, -3]
conditions:
  - {name: base, spec: ../../../examples/coin_gatherer_base.yaml}

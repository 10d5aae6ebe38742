# expect: :4 seeds: Input should be a valid list
name: bad
output_dir: /tmp/asa_bad_out
seeds: 3
conditions:
  - {name: base, spec: ../../../examples/coin_gatherer_base.yaml}

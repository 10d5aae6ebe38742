# expect: :4 workers: Input should be greater than or equal to 1
name: bad
output_dir: /tmp/asa_bad_out
workers: 0
conditions:
  - {name: base, spec: ../../../examples/coin_gatherer_base.yaml}

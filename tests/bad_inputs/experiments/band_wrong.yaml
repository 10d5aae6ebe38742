# expect: :4 band: List should have at most 2 items
name: bad
output_dir: /tmp/asa_bad_out
band: [5, 50, 95]
conditions:
  - {name: base, spec: ../../../examples/coin_gatherer_base.yaml}

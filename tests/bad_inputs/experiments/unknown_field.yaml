# expect: :4 sedes: Extra inputs are not permitted
name: bad
output_dir: /tmp/asa_bad_out
sedes: [0, 1]
conditions:
  - {name: base, spec: ../../../examples/coin_gatherer_base.yaml}

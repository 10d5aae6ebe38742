# expect: :5 \(column [0-9]+\): YAML syntax error
name: bad
output_dir: /tmp/asa_bad_out
conditions: [
  - {name: base, spec: ../../../examples/coin_gatherer_base.yaml}

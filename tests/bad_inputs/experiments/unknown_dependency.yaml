# expect: :8 conditions.1.reference_skill.at_iteration: 'asaa' is not an iteration nor a condition; did you mean 'asa'
name: bad
output_dir: /tmp/asa_bad_out
conditions:
  - {name: asa, spec: ../../../examples/coin_gatherer_base.yaml}
  - name: ideal
    spec: ../../../examples/coin_gatherer_base.yaml
    reference_skill: {name: ideal, at_iteration: asaa}

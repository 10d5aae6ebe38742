# expect: :5 conditions.0 \(base\): .*coin_gatherer_base.yaml \(override\) adapter.num_envs: Input should be greater than or equal to 1
name: bad
output_dir: /tmp/asa_bad_out
conditions:
  - name: base
    spec: ../../../examples/coin_gatherer_base.yaml
    overrides: {adapter: {num_envs: 0}}

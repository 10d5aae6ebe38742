# expect: :2 conditions: Field required
name: bad
output_dir: /tmp/asa_bad_out
seeds: [0]
conditions_: []

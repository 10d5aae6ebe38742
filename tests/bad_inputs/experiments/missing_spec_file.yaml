# expect: :6 conditions.0.spec: file .*nope.yaml not found
name: bad
output_dir: /tmp/asa_bad_out
conditions:
  - name: base
    spec: nope.yaml

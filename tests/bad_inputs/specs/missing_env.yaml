# expect: :2 env: missing required section
name: bad
budget: {iterations: 2}

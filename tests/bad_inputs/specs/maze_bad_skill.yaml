# expect: :3 env.skills.0: Input should be 'forward', 'backward', 'turn_left' or 'turn_right'
name: bad
env: {kind: asa/MazeBot-v0, skills: [forwad, turn_left]}
budget: {iterations: 2}

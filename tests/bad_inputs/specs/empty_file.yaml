# expect: :1 \(top level\): the spec must be a mapping

{{{ not: [yaml

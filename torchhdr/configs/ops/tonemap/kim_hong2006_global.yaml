# Kim & Hong 2006 global curve only (eq. 17), e = 0.3 as in the paper's experiments: no TV solve, one pass
op: tonemap.kim_hong2006
args: {local: false, e: 0.3}

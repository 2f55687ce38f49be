# Paper Table 1: 2 gbell MFs per input, 8 rules, first-order Sugeno, hybrid learning
_target_: anfis_torch.training.HybridANFISModule
partition: grid           # grid | subclust | fcm: the rule base (subclust/fcm: one rule per cluster of [x, y])
n_mfs: 2                  # grid: MFs per input, or one count per input, e.g. [3, 3, 2]
ik_n_mfs: 3               # grid: the IK and contact-normal banks' MFs per input (null: n_mfs); README "The data set"
n_rules: null             # subclust/fcm: rules per system (subclust null: MATLAB genfis2's own count)
subclust:                 # MATLAB genfis2 / subclust options (anfis_torch/cluster.py)
  radii: 0.5              # range of influence in the unit box, one value or one per input and the output
  squash: 1.25
  accept: 0.5
  reject: 0.15
  bounds: null            # [[min...], [max...]] scaling box; null: the data range
fcm:                      # MATLAB genfis3 / fcm options
  exponent: 2.0
  max_iter: 100
  min_improvement: 1.0e-5
  seed: 0                 # the random starting partition
mf: null                  # gbell | gauss | tri | trap; null: gbell on a grid, gauss on subclust/fcm (as MATLAB)
order: 1
optimizer: adam           # adam | jang
lr: 0.1                   # Adam: fraction of the input range per step; Jang: initial step
scaled: null              # range-scaled premise coordinates (null: adam yes, jang no)
ridge: 1.0e-10            # IK bank: relative ridge
solver: cholesky          # cholesky | eigh | pooled
pp_ridge: 0.1              # PP banks: ridge toward the pooled linear model (see README; chosen on the validation objective)
pp_solver: pooled
restore: best
select_on: val            # best epoch per system by: val (validation sequences) | train
dtype: ${data.dtype}

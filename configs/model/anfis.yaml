# Paper Table 1: 2 gbell MFs per input, 8 rules, first-order Sugeno, hybrid learning
_target_: anfis_torch.training.HybridANFISModule
n_mfs: 2
mf: gbell                 # gbell | gauss | tri | trap
order: 1
optimizer: adam           # adam | jang
lr: 0.05                  # Adam: fraction of the input range; Jang: initial step
scaled: null              # range-scaled premise coordinates (null: adam yes, jang no)
ridge: 1.0e-10
solver: cholesky          # cholesky | eigh
restore: best
select_on: train          # best epoch per system by: train | val (with data.val_source=sequences)
dtype: ${data.dtype}

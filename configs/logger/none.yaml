# no logger: python train.py logger=none

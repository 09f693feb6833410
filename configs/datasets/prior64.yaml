# The training set of the hybrid prior: 64 x 64 (the prior's input size), the default ranges.
# torchrecon dataset make configs/datasets/prior64.yaml --n 768 --out data/prior64 --workers 2
format: torchrecon.dataset_config
version: 1
size: 64
shard_size: 32
seed: 0
families: [waves, superquadric]

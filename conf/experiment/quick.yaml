# @package _global_
# About a minute on 2 cores for the nominal stage, about 11 for the whole DUGM-R pipeline: checks the
# stages end to end, not trained policies. The deltas for the chosen stage are in conf/experiment_stage/quick_<stage>.yaml.
#   dugmr stage=nominal experiment=quick
#   dugmr pipeline=dugm_r experiment=quick

# DUGM-R: the frozen nominal policy, the RVF and the recovery policy behind the hysteretic switch
# (paper, Eq. dugm-switching-rule; src/dugmr/control/switching.py). The four artifacts must come from one
# run (same observation type and config hash); the controller refuses a mix.
#   dugmr stage=evaluate controller=dugm_r benchmark=clinical
#   dugmr stage=evaluate controller=dugm_r controller.run=runs/dugm_r     # a pipeline's run directory
name: dugm_r
_target_: dugmr.control.switching.SwitchingController
run: checkpoints/dugm                 # the directory holding the artifacts below (unless given one by one)
checkpoint: ${.run}/nominal.pt        # the nominal policy (its config.yaml beside it gives the observation settings)
rvf: ${.run}/rvf.pt
recovery: ${.run}/recovery.pt
thresholds: ${.run}/thresholds.json
label: dugm + recovery        # the report maps it to the paper's "DUGM + recovery" row

# Ablation of DUGM-R: the same nominal policy, RVF and thresholds, but the "recovery policy" stops the robot
# (v = 0, w = 0) while the switch is on. Tells how much of DUGM-R's effect a learned recovery adds over
# simply halting when the RVF predicts a collision. docs/recovery.md.
#   dugmr stage=evaluate controller=dugm_stop benchmark=clinical
name: dugm_stop
_target_: dugmr.control.switching.SwitchingController
run: checkpoints/dugm
checkpoint: ${.run}/nominal.pt
rvf: ${.run}/rvf.pt
recovery: stop
thresholds: ${.run}/thresholds.json
label: dugm + stop-on-risk

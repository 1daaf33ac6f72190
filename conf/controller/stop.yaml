# controller=stop: v = 0, w = 0 every step (a floor for every metric). No parameters.
name: stop
_target_: dugmr.control.base.StopController

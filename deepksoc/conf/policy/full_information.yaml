# LQR on the true state: the floor no output-feedback policy can beat.
_target_: deepksoc.policies.FullInformationLQR.from_plant

# u = 0: a yardstick.
_target_: deepksoc.policies.ZeroInput.from_plant

# Light-dark (Platt et al. 2010): x+ = x + u + w, y = x + v, Σv(x) = (slope (light - x1)^2 + floor) I2.
_target_: deepksoc.systems.LightDarkSystem
name: light_dark
light: 5.0             # x1 of the light
slope: 0.5             # Σv per axis = 0.5 (5 - x1)^2 + 0.01
floor: 0.01
process_var: 0.01      # Σw = 0.01 I2
initial_mean: [2.0, 2.0]
initial_var: 5.0       # x0 ~ N([2, 2], 5 I2): the vehicle starts lost
informative_var: 1.0   # informative(x): measurement variance <= 1 (|5 - x1| <= 1.4)

# The same closed loop with a tighter box: theta(0.5) is about (2 theta0 + omega0 / 2) / e, above 0.8 from
# part of X0 (theta0 + omega0 / 4 > 1.087, about 64 % of it). Known answer: unsafe, with about 36 % of X0
# safe.
name: pendulum-window-missed
states: [theta, omega]
controls: [torque]
time: continuous
dynamics:
  theta: omega
  omega: 2*sin(theta) + 8*torque
period: 0.05
steps: 20
initial: {theta: [1.0, 1.175], omega: [0.0, 0.2]}
domain:  {theta: [0.2, 1.4],   omega: [-1.3, 0.5]}
controller:
  file: controller.onnx
spec:
  type: in_box_on_window
  set: {theta: [-0.2, 0.8]}
  window: [0.5, 1.0]

# A pendulum around its upright position (theta = 0) under a trained controller (make_controllers.py):
# the closed loop is close to theta'' = -4 theta - 4 omega (critically damped), so from X0 the angle falls
# below 0.91 by t = 0.5 and keeps falling. Known answer: the spec holds (safe).
name: pendulum-window-met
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
  set: {theta: [-0.2, 1.0]}
  window: [0.5, 1.0]

# A 4-D kinematic car (x, y, heading, speed) that starts at rest with heading 0 exactly (points in theta
# and v), accelerates towards speed 1 (a = 1.5 tanh(1 - v)) and steers onto the lane's centre
# (omega = 2 tanh(-2 y - 2.5 theta)); |y| never grows beyond its start (0.2). Known answer: it stays in
# the lane |y| <= 0.5 (safe).
name: car4d-stay-in-lane
states: [x, y, theta, v]
controls: [omega, a]
dynamics:
  x: v*cos(theta)
  y: v*sin(theta)
  theta: omega
  v: a
period: 0.1
steps: 20
initial: {x: [-0.1, 0.1], y: [-0.2, 0.2], theta: 0.0, v: 0.0}
domain:  {x: [-0.3, 2.5], y: [-0.6, 0.6], theta: [-1.0, 1.0], v: [-0.2, 1.2]}
controller: {file: controller.onnx}
spec:
  type: stay_in
  set: {y: [-0.5, 0.5]}

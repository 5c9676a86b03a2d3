# The same car cannot reach x >= 2 by T = 2 s: its speed stays below 1, so x(T) < 0.1 + 2 (about 1.3).
# Known answer: unsafe from all of X0 (safe part 0 %).
name: car4d-goal-missed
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
  type: goal_at_end
  set: {x: [2.0, 3.0]}

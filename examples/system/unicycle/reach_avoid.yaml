# A unicycle at speed 1 whose controller follows the line y = 1 (omega = 2 tanh(-2 (y - 1) - 2.5 theta)):
# it passes above the obstacle (y <= 0.4) and is in the goal at T = 2.5. It starts with heading 0 exactly
# (a point in theta). Known answer: safe (clearance about 0.4 from the obstacle, 0.4 inside the goal).
name: unicycle-reach-avoid
states: [x, y, theta]
controls: [v, omega]
dynamics:
  x: v*cos(theta)
  y: v*sin(theta)
  theta: omega
period: 0.1
steps: 25
initial: {x: [0.0, 0.2], y: [0.8, 1.2], theta: 0.0}
domain:  {x: [-0.5, 3.5], y: [-1.0, 2.0], theta: [-3.141592653589793, 3.141592653589793]}
periodic: [theta]
controller: {file: controller.onnx}
spec:
  type: reach_avoid
  goal: {x: [2.0, 3.2], y: [0.6, 1.4]}
  avoid: {x: [1.0, 1.6], y: [-1.0, 0.4]}

# The same loop with a taller obstacle (y <= 0.9): starts near y = 0.8 are still below 0.9 when they reach
# x = 1 (y - 1 = (y0 - 1)(4/3 e^-t - 1/3 e^-4t) in the linearised loop), so a sliver of X0 hits it.
# Known answer: unsafe.
name: unicycle-reach-avoid-missed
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
  avoid: {x: [1.0, 1.6], y: [-1.0, 0.9]}

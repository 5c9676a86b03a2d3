# A double integrator under the linear controller u = -x - 1.5 v (held for 0.1 s). With the held control
# the closed loop is exactly x_{k+1} = M x_k, M = [[1, D], [0, 1]] + [D^2/2, D]^T [-1, -1.5], so the state at
# T = 2 is M^20 x0 and the image of X0 is a parallelogram with corners x in [0.191, 0.307],
# v in [-0.343, -0.240]. Known answer: the goal holds at T (safe).
name: double-integrator-goal-met
states: [x, v]
controls: [u]
dynamics: {x: v, v: u}
period: 0.1
steps: 20
initial: {x: [0.8, 1.0], v: [-0.1, 0.1]}
domain:  {x: [-0.5, 1.5], v: [-1.0, 0.5]}
controller: {file: controller.onnx}
spec:
  type: goal_at_end
  set: {x: [0.1, 0.4], v: [-0.45, -0.15]}

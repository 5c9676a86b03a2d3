# The same closed loop with a goal that ends at x = 0.28: M^20 x0 has x > 0.28 from part of X0 (a half-plane
# of X0, its exact share from the closed form). Known answer: unsafe.
name: double-integrator-goal-missed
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
  set: {x: [0.1, 0.28], v: [-0.45, -0.15]}

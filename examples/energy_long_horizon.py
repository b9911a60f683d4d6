"""Long-horizon energy of the variational integrator against RK4 at a coarse step (the ``make demo`` picture).

Acrobot-v1's double pendulum from rest at q = (1, 0.5) rad for 1000 s at dt = 0.2 s: the DEL energy error
oscillates within a few percent and does not grow; RK4's drifts down without bound.

Run: ``python examples/energy_long_horizon.py [--steps N] [--out DIR]`` (writes ``DIR/demo.png``).
"""

from torchdyn_arm import demo

if __name__ == "__main__":
    demo.main()

"""The simulated vehicle's body: the paper's and the rigid-body models with rotor lag, the ground contact, RK4 over
a batch of vehicles, and the vehicle's physical parameters."""

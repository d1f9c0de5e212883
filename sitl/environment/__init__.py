"""What acts on the vehicle from outside: the mean wind and Dryden turbulence, the paper's periodic disturbance, the
seeded normals they draw."""

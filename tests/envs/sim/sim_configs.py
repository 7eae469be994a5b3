"""Small SimUR5Env configurations shared by the sim tests (64 x 64 over the paper's 0.448 m)."""

SMALL = dict(heightmap_size=64, heightmap_resolution=0.007, camera="orthographic",
             motion="kinematic")

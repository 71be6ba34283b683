# The unmodified tb3_sandbox.pgm read at twice its cell size (0.10 m instead of 0.05 m), so that
# the TurtleBot arena (about 6 m across) becomes a 12 m hall in which a 0.64 m wide wheelchair
# fits between the pillars. Every pixel, speck and unknown cell is the real SLAM map's.
image: tb3_sandbox.pgm
resolution: 0.100000
origin: [-20.000000, -20.000000, 0.000000]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196

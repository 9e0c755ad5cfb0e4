"""The independent check of a Result: the equations of motion with independently computed derivatives, the
tolerances each route promises, and the forward simulation of the plant driven by the computed inputs."""

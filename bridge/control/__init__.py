"""The paper's controller, pure: numbers in, numbers out.

Virtual structure (§II-A), Algorithm 1's node assignment, attraction to the dynamic node (eqs. 3-16),
limit-cycle avoidance (eqs. 17-19, Algorithm 2), the control law (eqs. 20-23), what each robot
perceives (obstacles and other robots as circles, merged clusters) and one agent per robot (Fig. 2).
Imports math, numpy, scipy and ``khepera.units`` only: no I/O, no clock. Choices where the paper is
silent are docs/controller.md's (section numbers as cited in each module).
"""

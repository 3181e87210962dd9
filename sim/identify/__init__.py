"""`ptdamp identify`: the drivetrain's [plant] fitted to bus logs of an excitation run
(docs/identification.md). This module stays light: the CLI reads the default from it."""

# the parameters fitted by default: the ones the body position shows (the gear's own mass,
# stiffness and damping sit above the band a held force excites, and are held)
DEFAULT_FIT = ("M_B", "M_E", "K_D", "K_B", "C_B", "C_D", "delta")

"""The optimiser: losses, schedule (clay phase, N_smooth, detaching), densification, loop."""

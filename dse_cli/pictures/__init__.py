"""Every picture and report: curves, behaviour plots and animations, world plots, run reports."""

"""The three scenes of Sun, Shen & How (2020), one module each."""

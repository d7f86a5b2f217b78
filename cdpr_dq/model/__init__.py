"""The cable robot: its parameter file, geometry and cable models, input checks, drawing."""

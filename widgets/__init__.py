"""Qt views built from models: calibration pages, plots, forms, monitor, FPV mirror."""

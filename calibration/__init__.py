"""calibration: camera-based flex-sensor calibration."""

"""What every device shares: the sample types and errors, reader threads and latest-value sources, drop counting, sample history, device status and serial port names."""

"""State estimation: the controller's state x (10,) from INS, drive and cylinder feedback."""

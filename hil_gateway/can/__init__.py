"""CAN interface: configuration, DBC codec, CiA 402 / CiA 301 definitions, NMEA 2000 fast packets, CRC, buses,
bus load."""

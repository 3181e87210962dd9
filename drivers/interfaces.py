"""The python-can interfaces the service is built and tested for, named once for the bus
port and the configuration (which must not import python-can to validate a file)."""

INTERFACES = ("socketcan", "udp_multicast", "virtual")

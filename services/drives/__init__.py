"""Emulated CiA 402 drives (minisim-drives): the drive core on the platform model, its object dictionaries
and EDS, and the CANopen slave side on a python-can bus."""

"""CANopen CiA 402 gateway: the master, the gateway core, the safety envelope, Kalman feedback and the cabin DBC."""

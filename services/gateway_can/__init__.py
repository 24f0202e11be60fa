"""CANopen CiA 402 gateway, drive emulator, plant models, safety envelope, Kalman feedback and cabin frames."""

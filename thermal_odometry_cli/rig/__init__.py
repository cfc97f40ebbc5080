"""The rig: drivers for the GY-MCU90640 camera board and the servo controller."""

// Host stand-in for avr-libc's <avr/sleep.h>: see ../Arduino.h.
#pragma once

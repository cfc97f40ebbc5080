// Host stand-in for avr-libc's <util/atomic.h>: the host test has no interrupts.
#pragma once
#define ATOMIC_RESTORESTATE 0
#define ATOMIC_BLOCK(type) for (int atomic_done_ = 0; !atomic_done_; atomic_done_ = 1)

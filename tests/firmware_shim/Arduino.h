// Host-side stand-ins for the Arduino API and the ATmega328P registers the
// todo_servo sketch uses, so that its logic can be compiled with g++ and driven
// from a test (tests/test_firmware.py). The real build is avr-gcc's
// (`todo rig firmware --build`, tests/test_avr.py).
#pragma once
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <algorithm>
typedef unsigned char byte;
template <class T, class L, class H> T constrain(T x, L lo, H hi) { return x < lo ? lo : (x > hi ? hi : x); }
using std::min;
using std::max;
// Timer1: the sketch's registers, kept as plain variables (main.cpp reads OCR1A).
#define _BV(b) (1u << (b))
static unsigned int TCCR1A, TCCR1B, ICR1, OCR1A, TIMSK1;
enum { WGM11 = 1, WGM12 = 3, WGM13 = 4, CS11 = 1, COM1A1 = 7, TOIE1 = 0 };
#define OUTPUT 1
inline void pinMode(int, int) {}
#define ISR(vector) void vector()
struct FakeSerial {
  std::string in;
  void begin(long) {}
  int available() { return (int)in.size(); }
  int read() { int c = (unsigned char)in[0]; in.erase(0, 1); return c; }
  void print(const char *s) { fputs(s, stdout); }
  void println(const char *s) { fputs(s, stdout); fputs("\r\n", stdout); }
};
static FakeSerial Serial;
// <avr/sleep.h> and interrupts: nothing to wait for on the host.
inline void cli() {}
inline void sei() {}
inline void set_sleep_mode(int) {}
inline void sleep_enable() {}
inline void sleep_cpu() {}
inline void sleep_disable() {}
#define SLEEP_MODE_IDLE 0

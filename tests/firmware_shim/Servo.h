// Host-side stand-ins for the Arduino API the todo_servo sketch uses, so that its
// logic can be compiled with g++ and driven from a test (tests/test_firmware.py).
#pragma once
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <algorithm>
typedef unsigned char byte;
static unsigned long fake_ms = 0;
inline unsigned long millis() { return fake_ms; }
template <class T, class L, class H> T constrain(T x, L lo, H hi) { return x < lo ? lo : (x > hi ? hi : x); }
using std::min;
using std::max;
struct FakeSerial {
  std::string in;
  void begin(long) {}
  int available() { return (int)in.size(); }
  int read() { int c = (unsigned char)in[0]; in.erase(0, 1); return c; }
  void print(const char *s) { fputs(s, stdout); }
  void println(const char *s) { fputs(s, stdout); fputs("\r\n", stdout); }
};
static FakeSerial Serial;
struct Servo {
  int us = 0;
  void attach(int) {}
  void writeMicroseconds(int v) { us = v; }
};

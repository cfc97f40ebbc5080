// Drives the sketch: each stdin line is "<ms> <command>" (command may be empty:
// just advance the clock to <ms>); the command is received at once, and the
// clock then runs to <ms>, Timer1 overflowing every 20 ms. Output to stdout.
#include "Arduino.h"
#include "../../thermal_odometry_cli/rig/firmware/todo_servo/todo_servo.ino"
static unsigned long fake_ms = 0;
int main() {
  setup();
  char buf[256];
  while (fgets(buf, sizeof buf, stdin)) {
    char *sp = strchr(buf, ' ');
    unsigned long until = strtoul(buf, NULL, 10);
    if (sp && sp[1] != '\n' && sp[1] != 0) Serial.in += std::string(sp + 1);
    loop();
    while (fake_ms < until) {
      fake_ms++;
      if (fake_ms % 20 == 0) TIMER1_OVF_vect();
      loop();
    }
  }
  return 0;
}

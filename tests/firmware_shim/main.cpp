// Drives the sketch: each stdin line is "<ms> <command>" (command may be empty:
// just advance the clock); the sketch's output goes to stdout.
#include "Servo.h"
#include "../../thermal_odometry_cli/rig/firmware/todo_servo/todo_servo.ino"
int main() {
  setup();
  char buf[256];
  while (fgets(buf, sizeof buf, stdin)) {
    char *sp = strchr(buf, ' ');
    unsigned long until = strtoul(buf, NULL, 10);
    if (sp && sp[1] != '\n' && sp[1] != 0) Serial.in += std::string(sp + 1);
    do {
      loop();
      if (fake_ms < until) fake_ms++;
    } while (fake_ms < until);
    loop();
  }
  return 0;
}

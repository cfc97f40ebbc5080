// todo_servo: the servo controller of the todo thermal-odometry rig.
//
// Drives one positional hobby servo (MG996R-like) through back-and-forth
// passes with a trapezoidal velocity profile, sets the pulse every 20 ms,
// and reports what it commands at 50 Hz. Line protocol at 115200 baud, every
// line ending in *XX (XOR of the bytes before '*', two hex digits) and '\n':
//
//   HELLO                 -> TODO-SERVO 1 fw=1.1.0 range=180 max=350
//   LIMITS lo hi accel    -> OK LIMITS      (deg, deg, deg/s^2)
//   PLAN speed passes     -> OK PLAN n      (queue a speed step; n queued, at most 32)
//   RUN                   -> OK RUN ms      (rest 0.5 s, then run the queue from the low limit)
//   STOP                  -> OK STOP        (decelerate to rest, clear the queue)
//   HOME                  -> OK HOME        (go to the low limit at 30 deg/s)
//   QUERY                 -> a status line now
//   anything else         -> ERR what
//
// Status, every 20 ms: S ms angle_cdeg speed_cdps phase pass
//   phase: I idle, A accelerating, C constant speed, D decelerating/reversing
//   It describes the pulse that began at ms (ms counts the 20 ms periods of the
//   pulse); RUN's ms is the first pulse of the run, its t = 0.
//
// A planned run follows the exact trapezoid of the host's SweepPlan
// (thermal_odometry_cli/rig/sweep.py), evaluated at every 20 ms step, not
// integrated: the pass boundaries are kept in microseconds since RUN.
//
// The pulse comes from Timer1's hardware PWM on pin 9 (OC1A; no Servo
// library, no interrupt jitter): fast PWM with TOP = ICR1, prescaler 8, so
// one timer tick is 0.5 us and one period exactly 20 ms of the crystal. The
// timer's overflow is the controller's clock: each period is one step, one
// new pulse width, one status line.
//
// Wiring: servo signal on pin 9, servo power from its own 5-6 V supply (not
// the Arduino's 5 V pin), grounds joined. See docs/hardware.md.

#include <Arduino.h>
#include <avr/sleep.h>
#include <util/atomic.h>

static const char FIRMWARE[] = "1.1.0";
static const int PROTOCOL = 1;
static const int SERVO_PIN = 9;  // OC1A on the ATmega328P (Uno, Nano)
static const float RANGE_DEG = 180.0;
static const float MAX_SPEED = 350.0;
static const float US_AT_0 = 1000.0;    // pulse at 0 deg
static const float US_AT_180 = 2000.0;  // pulse at 180 deg
static const unsigned int TICKS_PER_US = 2;  // 16 MHz / prescaler 8
static const unsigned int PERIOD_TICKS = 40000;  // 20 ms
static const unsigned long STEP_MS = 20;
static const unsigned long REST_MS = 500;  // SweepPlan.rest_s
static const float HOME_SPEED = 30.0;
static const int MAX_STEPS = 32;
static const int LINE_MAX = 64;

float lo = 0, hi = 180, accel = 1500;
float stepSpeed[MAX_STEPS];
int stepPasses[MAX_STEPS];
int queued = 0;

// What is being done: nothing, a planned run, braking to rest (STOP, and HOME
// while moving), or going home. Every motion is evaluated exactly from when it
// began, never integrated step by step.
enum Mode : byte { IDLE, RUNNING, STOPPING, HOMING };
Mode mode = IDLE;

// The commanded motion, as reported.
float angle = 0, speed = 0;  // deg, signed deg/s
char phase = 'I';
long passNo = -1;

// A planned run.
unsigned long runMs = 0;        // clock at RUN
unsigned long passStartUs = 0;  // start of the current pass, us since RUN
unsigned long passUs = 0;       // its duration
int step = -1, passesLeft = 0;
float passFrom = 0, passTo = 0, passSpeed = 0;

// Braking and going home.
unsigned long moveMs = 0;  // clock when it began
float moveFrom = 0, moveSpeed = 0, moveDecel = 0;
bool homeAfter = false;

volatile unsigned long periods = 0;  // Timer1 overflows since setup
unsigned long stepsDone = 0;         // of which handled
unsigned long clockMs = 0;           // the controller's clock: 20 ms per period
// The motion state (angle, speed, phase, passNo) is always that of the next
// period's pulse, already in OCR1A: at each overflow the period that begins is
// reported (its pulse carries the state computed one period before), then the
// state of the period after it is computed and written.
char lastStatus[LINE_MAX];           // QUERY's answer: the line of the period now

char line[LINE_MAX];
int lineLen = 0;
bool lineTooLong = false;

ISR(TIMER1_OVF_vect) { periods++; }

byte checksum(const char *s) {
  byte x = 0;
  while (*s) x ^= (byte)*s++;
  return x;
}

void sendLine(const char *body) {
  char cs[4];
  sprintf(cs, "*%02X", checksum(body));
  Serial.print(body);
  Serial.println(cs);  // println ends with \r\n; the host strips the \r
}

// OCR1A is double-buffered in this mode: the width written now is the next
// period's pulse, which is (OCR1A + 1) ticks long.
void writeServo() {
  float us = US_AT_0 + (US_AT_180 - US_AT_0) * angle / RANGE_DEG;
  OCR1A = (unsigned int)(us * TICKS_PER_US + 0.5) - 1;
}

// TOP and the first width are set before the clock starts (simavr reads TOP
// when the mode is set; the chip would not mind either order).
void servoBegin() {
  pinMode(SERVO_PIN, OUTPUT);
  ICR1 = PERIOD_TICKS - 1;
  writeServo();
  TCCR1A = _BV(COM1A1) | _BV(WGM11);  // clear OC1A at the match, set at BOTTOM
  TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS11);  // mode 14, prescaler 8
  TIMSK1 = _BV(TOIE1);
}

void sendStatus(unsigned long ms) {
  sprintf(lastStatus, "S %lu %ld %ld %c %ld", ms, (long)lround(angle * 100),
          (long)lround(speed * 100), phase, passNo);
  sendLine(lastStatus);
}

float passSeconds(float v) { return (hi - lo) / v + v / accel; }

// The next pass of the plan, starting where the last one ended; false when
// the plan is done.
bool nextPass() {
  while (passesLeft == 0) {
    if (step + 1 >= queued) return false;
    step++;
    passesLeft = stepPasses[step];
  }
  passesLeft--;
  passStartUs += passUs;
  passFrom = passNo < 0 ? lo : passTo;
  passTo = passFrom == lo ? hi : lo;
  passSpeed = stepSpeed[step];
  passUs = (unsigned long)(passSeconds(passSpeed) * 1e6 + 0.5);
  passNo++;
  return true;
}

// The commanded motion tau s into a trapezoid of dur s from `from` to `to`
// (cruise speed v, acceleration accel): accelerate, cruise, decelerate to rest.
void trapezoid(float tau, float dur, float from, float to, float v) {
  float ta = v / accel, dist;
  float dir = to > from ? 1 : -1;
  if (tau < ta) {
    dist = 0.5 * accel * tau * tau;
    speed = accel * tau;
    phase = 'A';
  } else if (tau < dur - ta) {
    dist = 0.5 * accel * ta * ta + v * (tau - ta);
    speed = v;
    phase = 'C';
  } else {
    float left = dur - tau;
    dist = fabs(to - from) - 0.5 * accel * left * left;
    speed = accel * left;
    phase = 'D';
  }
  angle = from + dir * dist;
  speed *= dir;
}

// The plan's trapezoid at t ms since RUN (SweepPlan.angle and sweep.command).
void planAt(unsigned long t) {
  if (t < REST_MS) {
    angle = lo; speed = 0; phase = 'I'; passNo = -1;
    return;
  }
  unsigned long us = t * 1000UL;
  if (passNo < 0) {
    passStartUs = REST_MS * 1000UL;
    passUs = 0;
  }
  while (passNo < 0 || us >= passStartUs + passUs) {
    if (!nextPass()) {  // done: at rest at the end of the last pass
      angle = passTo; speed = 0; phase = 'I';
      mode = IDLE; queued = 0;
      return;
    }
  }
  trapezoid((us - passStartUs) * 1e-6, passUs * 1e-6, passFrom, passTo, passSpeed);
}

// Home: from where the servo came to rest to the low limit at HOME_SPEED (a
// triangle where the way is too short to reach it), t ms after it began.
void homeAt(unsigned long t) {
  float d = fabs(moveFrom - lo);
  float v = min(HOME_SPEED, (float)sqrt(accel * d));
  float dur = d / v + v / accel;
  if (t * 1e-3 >= dur) {
    angle = lo; speed = 0; phase = 'I'; mode = IDLE;
    return;
  }
  trapezoid(t * 1e-3, dur, moveFrom, lo, v);
}

void startHome(unsigned long ms) {
  if (fabs(angle - lo) < 0.005) { angle = lo; mode = IDLE; phase = 'I'; return; }
  moveMs = ms; moveFrom = angle; mode = HOMING;
}

// Braking from moveSpeed at moveDecel, at clock ms; then home, or rest.
void stopAt(unsigned long ms) {
  float tau = (ms - moveMs) * 1e-3, dir = moveSpeed >= 0 ? 1 : -1;
  float ts = fabs(moveSpeed) / moveDecel;
  if (tau >= ts) {
    angle = constrain(moveFrom + dir * moveSpeed * moveSpeed / (2 * moveDecel), lo, hi);
    speed = 0; phase = 'I'; mode = IDLE;
    if (homeAfter) startHome(ms);
    return;
  }
  speed = moveSpeed - dir * moveDecel * tau;
  angle = moveFrom + moveSpeed * tau - dir * 0.5 * moveDecel * tau * tau;
  phase = 'D';
}

// STOP (and HOME): brake to rest at the acceleration, or harder where the limit
// is nearer than the stopping distance, so that it never passes a limit.
void startStop(bool home) {
  queued = 0;
  homeAfter = home;
  if (speed == 0) {
    phase = 'I'; mode = IDLE;
    if (home) startHome(clockMs + STEP_MS);
    return;
  }
  float room = speed > 0 ? hi - angle : angle - lo;
  moveDecel = room > 0 ? max(accel, speed * speed / (2 * room)) : 1e6;
  moveMs = clockMs + STEP_MS;  // from the next pulse on: it is the state now
  moveFrom = angle; moveSpeed = speed;
  mode = STOPPING;
}

void stepAt(unsigned long ms) {
  if (mode == RUNNING) planAt(ms - runMs);
  else if (mode == STOPPING) stopAt(ms);
  else if (mode == HOMING) homeAt(ms - moveMs);
}

// The next space-separated number of a command, or false.
bool number(char **p, float *out) {
  char *tok = strtok(*p, " ");
  *p = NULL;
  if (!tok) return false;
  char *end;
  *out = strtod(tok, &end);
  return *end == 0;
}

void handle(char *body) {
  char reply[LINE_MAX];
  float a, b, c;
  char *p;
  if (strcmp(body, "HELLO") == 0) {
    sprintf(reply, "TODO-SERVO %d fw=%s range=%d max=%d", PROTOCOL, FIRMWARE, (int)RANGE_DEG,
            (int)MAX_SPEED);
    sendLine(reply);
  } else if (strncmp(body, "LIMITS ", 7) == 0) {
    p = body + 7;
    if (!number(&p, &a) || !number(&p, &b) || !number(&p, &c) || strtok(NULL, " ")) {
      sendLine("ERR bad arguments");
    } else if (a < 0 || b > RANGE_DEG || b <= a || c <= 0) {
      sendLine("ERR limits");
    } else if (mode != IDLE) {
      sendLine("ERR moving");
    } else {
      lo = a; hi = b; accel = c;
      sendLine("OK LIMITS");
    }
  } else if (strncmp(body, "PLAN ", 5) == 0) {
    p = body + 5;
    if (!number(&p, &a) || !number(&p, &b) || strtok(NULL, " ") || b != (int)b) {
      sendLine("ERR bad arguments");
    } else if (queued >= MAX_STEPS || a <= 0 || a > MAX_SPEED || b < 1) {
      sendLine("ERR plan");
    } else if (mode != IDLE) {
      sendLine("ERR moving");
    } else {
      stepSpeed[queued] = a;
      stepPasses[queued] = (int)b;
      queued++;
      sprintf(reply, "OK PLAN %d", queued);
      sendLine(reply);
    }
  } else if (strcmp(body, "RUN") == 0) {
    if (queued == 0) { sendLine("ERR nothing planned"); return; }
    for (int i = 0; i < queued; i++) {
      if (stepSpeed[i] * stepSpeed[i] / accel >= hi - lo) { sendLine("ERR too fast for the limits"); return; }
    }
    runMs = clockMs + STEP_MS;  // t = 0 is the next pulse, the first of the run
    step = -1; passesLeft = 0; passNo = -1; passTo = lo;
    mode = RUNNING;
    stepAt(runMs);
    writeServo();
    sprintf(reply, "OK RUN %lu", runMs);
    sendLine(reply);
  } else if (strcmp(body, "STOP") == 0) {
    startStop(false);
    sendLine("OK STOP");
  } else if (strcmp(body, "HOME") == 0) {
    startStop(true);
    sendLine("OK HOME");
  } else if (strcmp(body, "QUERY") == 0) {
    sendLine(lastStatus);
  } else {
    sendLine("ERR unknown command");
  }
}

void readSerial() {
  while (Serial.available()) {
    char c = Serial.read();
    if (c == '\r') continue;
    if (c != '\n') {
      if (lineLen < LINE_MAX - 1) line[lineLen++] = c;
      else lineTooLong = true;
      continue;
    }
    line[lineLen] = 0;
    lineLen = 0;
    if (lineTooLong) { lineTooLong = false; sendLine("ERR line too long"); continue; }
    char *star = strrchr(line, '*');
    if (!star) { sendLine("ERR no checksum"); continue; }
    *star = 0;
    if (strtol(star + 1, NULL, 16) != checksum(line)) { sendLine("ERR checksum"); continue; }
    handle(line);
  }
}

void setup() {
  Serial.begin(115200);
  angle = lo;
  sprintf(lastStatus, "S 0 0 0 I -1");
  servoBegin();
  set_sleep_mode(SLEEP_MODE_IDLE);  // the UART and the timers run on
}

void loop() {
  readSerial();
  unsigned long now;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { now = periods; }
  while (stepsDone < now) {  // one step per period, none skipped if the loop was late
    stepsDone++;
    clockMs = stepsDone * STEP_MS;
    sendStatus(clockMs);        // the pulse that began now
    stepAt(clockMs + STEP_MS);  // and the next one
    writeServo();
  }
  // Nothing to do until the next interrupt (a byte, the next period, timer0's
  // tick): sleep. sei() lets the next instruction, sleep, run before any
  // interrupt, so one that came after the check still wakes it.
  cli();
  if (!Serial.available() && stepsDone == periods) {
    sleep_enable();
    sei();
    sleep_cpu();
    sleep_disable();
  }
  sei();
}

// todo_servo: the servo controller of the todo thermal-odometry rig.
//
// Drives one positional hobby servo (MG996R-like) through back-and-forth
// passes with a trapezoidal velocity profile, updating the pulse every 20 ms,
// and reports what it commands at 50 Hz. Line protocol at 115200 baud, every
// line ending in *XX (XOR of the bytes before '*', two hex digits) and '\n':
//
//   HELLO                 -> TODO-SERVO 1 fw=1.0.0 range=180 max=350
//   LIMITS lo hi accel    -> OK LIMITS      (deg, deg, deg/s^2)
//   PLAN speed passes     -> OK PLAN n      (queue a speed step; n queued)
//   RUN                   -> OK RUN ms      (rest 0.5 s, then run the queue from the low limit)
//   STOP                  -> OK STOP        (decelerate to rest, clear the queue)
//   HOME                  -> OK HOME        (go to the low limit at 30 deg/s)
//   QUERY                 -> a status line now
//   anything else         -> ERR what
//
// Status, every 20 ms: S ms angle_cdeg speed_cdps phase pass
//   phase: I idle, A accelerating, C constant speed, D decelerating/reversing
//
// Wiring: servo signal on pin 9, servo power from its own 5-6 V supply (not
// the Arduino's 5 V pin), grounds joined. See docs/hardware.md.

#include <Servo.h>

static const char *FIRMWARE = "1.0.0";
static const int PROTOCOL = 1;
static const int SERVO_PIN = 9;
static const float RANGE_DEG = 180.0;
static const float MAX_SPEED = 350.0;
static const float US_AT_0 = 1000.0;   // pulse at 0 deg
static const float US_AT_180 = 2000.0; // pulse at 180 deg
static const unsigned long TICK_MS = 20;
static const int MAX_STEPS = 32;

Servo servo;

float lo = 0, hi = 180, accel = 1500;
float stepSpeed[MAX_STEPS];
int stepPasses[MAX_STEPS];
int queued = 0, current = -1, passesLeft = 0;

// Motion state of the current pass.
float angle = 0, speed = 0;      // commanded angle (deg) and signed speed (deg/s)
float target = 0, cruise = 0;    // end of the pass and its cruise speed (signed)
char phase = 'I';
long passNo = -1;
unsigned long lastTick = 0;
int restTicks = 0;

char line[64];
int lineLen = 0;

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

void writeServo() {
  float us = US_AT_0 + (US_AT_180 - US_AT_0) * angle / RANGE_DEG;
  servo.writeMicroseconds((int)(us + 0.5));
}

void sendStatus(unsigned long ms) {
  char body[64];
  sprintf(body, "S %lu %ld %ld %c %ld", ms, (long)lround(angle * 100), (long)lround(speed * 100),
          phase, passNo);
  sendLine(body);
}

void startPass() {
  // Passes alternate: from the low limit up (positive, counter-clockwise), then down.
  bool up = angle < (lo + hi) / 2;
  target = up ? hi : lo;
  cruise = up ? stepSpeed[current] : -stepSpeed[current];
  phase = 'A';
  passNo++;
}

bool nextPass() {
  while (passesLeft == 0) {
    if (current + 1 >= queued) return false;
    current++;
    passesLeft = stepPasses[current];
  }
  passesLeft--;
  startPass();
  return true;
}

// One 20 ms step of the trapezoid: brake if moving away from the target,
// accelerate towards the cruise speed, and decelerate in time to stop exactly
// at the target.
void tick(float dt) {
  if (restTicks > 0) {  // RUN rests 0.5 s at the low limit (idle) before the first pass
    if (--restTicks == 0 && !nextPass()) phase = 'I';
    return;
  }
  if (phase == 'I') return;
  float toGo = target - angle;
  float dir = toGo >= 0 ? 1 : -1;
  if (speed * dir < 0) {
    // Moving away from the target (HOME or STOP while going the other way): brake.
    phase = 'D';
    float dv = accel * dt;
    speed = fabs(speed) <= dv ? 0 : speed + dir * dv;
  } else {
    float stopping = speed * speed / (2 * accel);
    if (fabs(toGo) <= stopping + fabs(speed) * dt * 0.5) {
      phase = 'D';
      speed -= dir * accel * dt;
      if (speed * dir <= 0 || fabs(toGo) < 0.01) {
        angle = target;
        speed = 0;
        if (!nextPass()) phase = 'I';
        return;
      }
    } else if (fabs(speed) < fabs(cruise)) {
      phase = 'A';
      speed += dir * accel * dt;
      if (fabs(speed) >= fabs(cruise)) {
        speed = dir * fabs(cruise);
        phase = 'C';
      }
    } else {
      phase = 'C';
    }
  }
  angle += speed * dt;
  if (angle <= lo || angle >= hi) {  // never past a limit: stop there
    angle = constrain(angle, lo, hi);
    if ((angle == lo && speed < 0) || (angle == hi && speed > 0)) speed = 0;
    if (speed == 0 && fabs(target - angle) < 0.01 && !nextPass()) phase = 'I';
  }
}

void handle(char *body) {
  char reply[64];
  if (strcmp(body, "HELLO") == 0) {
    sprintf(reply, "TODO-SERVO %d fw=%s range=%d max=%d", PROTOCOL, FIRMWARE, (int)RANGE_DEG,
            (int)MAX_SPEED);
    sendLine(reply);
  } else if (strncmp(body, "LIMITS ", 7) == 0) {
    float a, b, c;
    char *p = body + 7;
    a = atof(strtok(p, " "));
    b = atof(strtok(NULL, " "));
    c = atof(strtok(NULL, " "));
    if (a < 0 || b > RANGE_DEG || b <= a || c <= 0) { sendLine("ERR limits"); return; }
    lo = a; hi = b; accel = c;
    sendLine("OK LIMITS");
  } else if (strncmp(body, "PLAN ", 5) == 0) {
    float v = atof(strtok(body + 5, " "));
    int n = atoi(strtok(NULL, " "));
    if (queued >= MAX_STEPS || v <= 0 || v > MAX_SPEED || n < 1) { sendLine("ERR plan"); return; }
    stepSpeed[queued] = v;
    stepPasses[queued] = n;
    queued++;
    sprintf(reply, "OK PLAN %d", queued);
    sendLine(reply);
  } else if (strcmp(body, "RUN") == 0) {
    if (queued == 0) { sendLine("ERR nothing planned"); return; }
    current = -1;
    passesLeft = 0;
    angle = lo;  // RUN starts from the low limit (HOME first)
    speed = 0;
    lastTick = millis();
    restTicks = 500 / TICK_MS;  // as SweepPlan.rest_s; then the first pass
    phase = 'I';
    sprintf(reply, "OK RUN %lu", lastTick);
    sendLine(reply);
  } else if (strcmp(body, "STOP") == 0) {
    queued = 0; current = -1; passesLeft = 0; restTicks = 0;
    // Decelerate from here: aim just far enough to stop, never past a limit.
    float dir = speed >= 0 ? 1 : -1;
    target = constrain(angle + dir * speed * speed / (2 * accel), lo, hi);
    cruise = speed;
    if (speed == 0) phase = 'I';
    sendLine("OK STOP");
  } else if (strcmp(body, "HOME") == 0) {
    queued = 0; current = -1; passesLeft = 0; restTicks = 0;
    target = lo; cruise = -30; phase = (angle == lo && speed == 0) ? 'I' : 'A';
    sendLine("OK HOME");
  } else if (strcmp(body, "QUERY") == 0) {
    sendStatus(millis());
  } else {
    sendLine("ERR unknown command");
  }
}

void readSerial() {
  while (Serial.available()) {
    char c = Serial.read();
    if (c == '\r') continue;
    if (c != '\n') {
      if (lineLen < (int)sizeof(line) - 1) line[lineLen++] = c;
      continue;
    }
    line[lineLen] = 0;
    lineLen = 0;
    char *star = strrchr(line, '*');
    if (!star) { sendLine("ERR no checksum"); continue; }
    *star = 0;
    if (strtol(star + 1, NULL, 16) != checksum(line)) { sendLine("ERR checksum"); continue; }
    handle(line);
  }
}

void setup() {
  Serial.begin(115200);
  servo.attach(SERVO_PIN);
  angle = lo;
  writeServo();
  lastTick = millis();
}

void loop() {
  readSerial();
  unsigned long now = millis();
  if (now - lastTick >= TICK_MS) {
    lastTick += TICK_MS;
    tick(TICK_MS / 1000.0);
    writeServo();
    sendStatus(lastTick);
  }
}

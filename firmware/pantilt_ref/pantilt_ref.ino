// PoseDetector pan-tilt reference firmware: the line protocol of docs/pantilt.md, version 1.
//
// Any Arduino with the Servo library: pan servo on pin 9, tilt servo on pin 10, 115200 8N1.
// One command per line, one reply line per command. The same file is compiled for the host
// (firmware/host: g++ and a shim of the Arduino calls) and tested over a pty with the real
// Python driver, so what is flashed is what is tested.

#include <Arduino.h>
#include <Servo.h>

static const char FIRMWARE[] = "ptref";
static const char FIRMWARE_VERSION[] = "1.0.0";
static const int PROTOCOL_VERSION = 1;
static const int PINS[2] = {9, 10};
static const long US_MIN = 500;  // pulses accepted by T, µs (0 = pulses off)
static const long US_MAX = 2500;
static const long HOME_US = 1500;
static const long LIMIT_MAX = 65535;  // S (µs/s) and A (µs/s²)
static const unsigned MAX_LINE = 63;
static const unsigned long MAX_STEP_MS = 1000;  // after a stall, catch up at most this much motion

struct Axis {
  Servo servo;
  long target;  // µs, 0 = pulses off
  float pos;    // µs being sent
  float vel;    // µs/s, signed
  float rate;   // µs/s, 0 = unlimited
  float accel;  // µs/s², 0 = unlimited
};

static Axis axes[2];
static char line[MAX_LINE + 1];
static unsigned lineLen;
static bool overflow;
static unsigned long lastMs;

static void printBanner() {
  Serial.print("PANTILT ");
  Serial.print((long)PROTOCOL_VERSION);
  Serial.print(" ");
  Serial.print(FIRMWARE);
  Serial.print(" ");
  Serial.println(FIRMWARE_VERSION);
}

// Move pos toward target for dt s under the rate and acceleration limits, braking in time
// to stop on the target (the same law as posedetector.pantilt.dynamics.slew_step).
static void slewStep(Axis &a, float dt) {
  float d = (float)a.target - a.pos;
  if (d == 0.0f && a.vel == 0.0f) return;
  if (a.rate <= 0.0f && a.accel <= 0.0f) {
    a.pos = (float)a.target;
    a.vel = 0.0f;
    return;
  }
  if (a.accel <= 0.0f) {
    float step = fabsf(d) < a.rate * dt ? fabsf(d) : a.rate * dt;
    a.pos += d > 0 ? step : -step;
    a.vel = (d > 0 ? step : -step) / dt;
    return;
  }
  float cap = sqrtf(2.0f * a.accel * fabsf(d));
  if (a.rate > 0.0f && a.rate < cap) cap = a.rate;
  float want = d > 0 ? cap : -cap;
  float dv = want - a.vel;
  float maxDv = a.accel * dt;
  if (dv > maxDv) dv = maxDv;
  if (dv < -maxDv) dv = -maxDv;
  a.vel += dv;
  float next = a.pos + a.vel * dt;
  if (((float)a.target - next) * d <= 0.0f) {
    a.pos = (float)a.target;
    a.vel = 0.0f;
  } else {
    a.pos = next;
  }
}

static long pulseOf(const Axis &a) { return a.target ? (long)(a.pos + 0.5f) : 0; }

static void output(Axis &a, int pin) {
  if (!a.target) {
    if (a.servo.attached()) a.servo.detach();
    return;
  }
  // Explicit limits: the library's default 544-2400 µs would clip our 500-2500 range.
  if (!a.servo.attached()) a.servo.attach(pin, (int)US_MIN, (int)US_MAX);
  a.servo.writeMicroseconds((int)pulseOf(a));
}

static void setTarget(Axis &a, long us) {
  // From "off" there is no pulse to slew from; without limits there is no slew at all.
  if (us && (!a.target || (a.rate <= 0.0f && a.accel <= 0.0f))) {
    a.pos = (float)us;
    a.vel = 0.0f;
  }
  if (!us) a.vel = 0.0f;
  a.target = us;
}

static bool isSpace(char c) { return c == ' ' || c == '\t'; }

// Split line into at most 4 words; returns the word count (5 means "too many").
static int split(char *s, char *words[4]) {
  int n = 0;
  while (*s) {
    while (isSpace(*s)) *s++ = '\0';
    if (!*s) break;
    if (n == 4) return 5;
    words[n++] = s;
    while (*s && !isSpace(*s)) s++;
  }
  return n;
}

// An unsigned decimal of at most 6 digits.
static bool parseNumber(const char *s, long &out) {
  unsigned len = 0;
  long v = 0;
  for (; s[len]; len++) {
    if (s[len] < '0' || s[len] > '9' || len >= 6) return false;
    v = v * 10 + (s[len] - '0');
  }
  if (!len) return false;
  out = v;
  return true;
}

static void reply(const char *text) { Serial.println(text); }

static void handleLine() {
  char *w[4];
  int n = split(line, w);
  if (n == 0) return;  // empty line: no reply
  const char *cmd = w[0];
  if (!strcmp(cmd, "HELLO") || !strcmp(cmd, "?") || !strcmp(cmd, "H") || !strcmp(cmd, "R")) {
    if (n != 1) return reply("ERR 2 bad arguments");
    if (cmd[0] == 'H' && cmd[1] == 'E') return printBanner();
    if (cmd[0] == '?') {
      Serial.print("POS ");
      Serial.print(pulseOf(axes[0]));
      Serial.print(" ");
      Serial.println(pulseOf(axes[1]));
      return;
    }
    for (int i = 0; i < 2; i++) setTarget(axes[i], cmd[0] == 'H' ? HOME_US : 0);
    return reply("OK");
  }
  if (!strcmp(cmd, "T") || !strcmp(cmd, "S") || !strcmp(cmd, "A")) {
    long v[2];
    if (n != 3 || !parseNumber(w[1], v[0]) || !parseNumber(w[2], v[1])) return reply("ERR 2 bad arguments");
    for (int i = 0; i < 2; i++) {
      bool ok = cmd[0] == 'T' ? (v[i] == 0 || (v[i] >= US_MIN && v[i] <= US_MAX)) : v[i] <= LIMIT_MAX;
      if (!ok) return reply("ERR 3 out of range");
    }
    for (int i = 0; i < 2; i++) {
      if (cmd[0] == 'T') setTarget(axes[i], v[i]);
      else if (cmd[0] == 'S') axes[i].rate = (float)v[i];
      else axes[i].accel = (float)v[i];
    }
    return reply("OK");
  }
  reply("ERR 1 unknown command");
}

void setup() {
  Serial.begin(115200);
  for (int i = 0; i < 2; i++) {
    if (axes[i].servo.attached()) axes[i].servo.detach();
    axes[i].target = 0;
    axes[i].pos = axes[i].vel = axes[i].rate = axes[i].accel = 0.0f;
  }
  lineLen = 0;
  overflow = false;
  lastMs = millis();
  printBanner();
}

void loop() {
  // Motion first, then commands: a command applies after the motion up to the moment it arrived.
  unsigned long now = millis();
  unsigned long due = now - lastMs;
  if (due) {
    lastMs = now;
    if (due > MAX_STEP_MS) due = MAX_STEP_MS;
    for (int i = 0; i < 2; i++) {
      if (!axes[i].target) continue;
      for (unsigned long k = 0; k < due; k++) slewStep(axes[i], 0.001f);
      output(axes[i], PINS[i]);
    }
  }
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\r') continue;
    if (c != '\n') {
      if (lineLen >= MAX_LINE) overflow = true;
      else line[lineLen++] = c;
      continue;
    }
    line[lineLen] = '\0';
    bool tooLong = overflow;
    lineLen = 0;
    overflow = false;
    if (tooLong) reply("ERR 4 line too long");
    else handleLine();
    for (int i = 0; i < 2; i++) output(axes[i], PINS[i]);
  }
}

// The Arduino calls on a Linux host, and a main() that plays the board.
//
//   pantilt_host            serial line on stdin/stdout (type commands by hand)
//   pantilt_host --pty      make a pty, print "PTY /dev/pts/N", serve it; like an AVR board, the
//                           firmware restarts (setup()) each time the port is opened, after
//                           --boot-ms (default 100), and input during the boot is lost; between
//                           a close and the next open it keeps running
//   --trace                 log every pulse change to stderr
//
// Bytes reach the sketch at the wire's pace (115200 baud: ~11.5 bytes/ms) through a 64-byte receive
// buffer, as on an AVR: a sketch that stops reading for a while loses data, as it would on a board.
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "Arduino.h"
#include "Servo.h"

void setup();
void loop();

HardwareSerial Serial;

namespace {

int g_in = 0;
int g_out = 1;
bool g_trace = false;
const size_t RX_SIZE = 64;
uint8_t g_rx[RX_SIZE];
size_t g_rx_head = 0, g_rx_len = 0;
const size_t WIRE_SIZE = 1 << 16;
uint8_t g_wire[WIRE_SIZE];  // bytes "on the wire": read from the OS, not yet received by the UART
size_t g_wire_head = 0, g_wire_len = 0;
unsigned long g_wire_ms = 0;
Servo *g_servos[16];
int g_nservos = 0;

void wire_push(const uint8_t *data, size_t n) {
  for (size_t i = 0; i < n && g_wire_len < WIRE_SIZE; i++) g_wire[(g_wire_head + g_wire_len++) % WIRE_SIZE] = data[i];
}

// Move the bytes that have arrived by now (at 115200 baud) from the wire into the receive buffer.
void uart_receive() {
  unsigned long now = millis();
  size_t due = (size_t)(now - g_wire_ms) * 12;
  if (!due) return;
  g_wire_ms = now;
  while (due-- && g_wire_len) {
    uint8_t c = g_wire[g_wire_head];
    g_wire_head = (g_wire_head + 1) % WIRE_SIZE;
    g_wire_len--;
    if (g_rx_len < RX_SIZE) g_rx[(g_rx_head + g_rx_len++) % RX_SIZE] = c;  // else: overrun, dropped
  }
}

void out(const char *s, size_t n) {
  while (n) {
    ssize_t k = ::write(g_out, s, n);
    if (k <= 0) return;  // port closed: the bytes go nowhere, as on a board without a host
    s += k;
    n -= (size_t)k;
  }
}

// Returns false when the other side hung up (pty slave closed, stdin at end of file).
bool pump(int timeout_ms) {
  struct pollfd p = {g_in, POLLIN, 0};
  int r = poll(&p, 1, timeout_ms);
  uart_receive();
  if (r <= 0) return true;
  if (p.revents & POLLIN) {
    uint8_t buf[256];
    ssize_t n = ::read(g_in, buf, sizeof buf);
    if (n <= 0) return false;
    wire_push(buf, (size_t)n);
    return true;
  }
  return !(p.revents & (POLLHUP | POLLERR | POLLNVAL));
}

void power_on_reset() {
  for (int i = 0; i < g_nservos; i++) g_servos[i]->detach();
  g_rx_head = g_rx_len = 0;
  g_wire_head = g_wire_len = 0;
  g_wire_ms = millis();
}

}  // namespace

unsigned long millis() {
  static struct timespec t0;
  static bool started = false;
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  if (!started) {
    t0 = t;
    started = true;
  }
  return (unsigned long)((t.tv_sec - t0.tv_sec) * 1000L + (t.tv_nsec - t0.tv_nsec) / 1000000L);
}

void delay(unsigned long ms) {
  unsigned long end = millis() + ms;
  while (millis() < end) usleep(500);
}

void HardwareSerial::begin(unsigned long) {}
int HardwareSerial::available() { return (int)g_rx_len; }
int HardwareSerial::read() {
  if (!g_rx_len) return -1;
  uint8_t c = g_rx[g_rx_head];
  g_rx_head = (g_rx_head + 1) % RX_SIZE;
  g_rx_len--;
  return c;
}
size_t HardwareSerial::write(uint8_t b) {
  out((const char *)&b, 1);
  return 1;
}
size_t HardwareSerial::print(const char *s) {
  size_t n = strlen(s);
  out(s, n);
  return n;
}
size_t HardwareSerial::print(long v) {
  char buf[24];
  int n = snprintf(buf, sizeof buf, "%ld", v);
  out(buf, (size_t)n);
  return (size_t)n;
}
size_t HardwareSerial::println(const char *s) { return print(s) + println(); }
size_t HardwareSerial::println(long v) { return print(v) + println(); }
size_t HardwareSerial::println() {
  out("\r\n", 2);
  return 2;
}
void HardwareSerial::flush() {}

Servo::Servo() {
  if (g_nservos < 16) g_servos[g_nservos++] = this;
}
Servo::~Servo() {}
uint8_t Servo::attach(int pin) { return attach(pin, 544, 2400); }
uint8_t Servo::attach(int pin, int min_us, int max_us) {
  pin_ = pin;
  min_us_ = min_us;
  max_us_ = max_us;
  attached_ = true;
  if (g_trace) fprintf(stderr, "servo pin %d attached\n", pin_);
  return 0;
}
void Servo::detach() {
  if (attached_ && g_trace) fprintf(stderr, "servo pin %d detached\n", pin_);
  attached_ = false;
}
bool Servo::attached() { return attached_; }
void Servo::writeMicroseconds(int us) {
  if (us < min_us_) us = min_us_;  // the library clamps to the attach() limits
  if (us > max_us_) us = max_us_;
  if (us != us_ && g_trace) fprintf(stderr, "servo pin %d %d us\n", pin_, us);
  us_ = us;
}
int Servo::readMicroseconds() { return us_; }

int main(int argc, char **argv) {
  bool use_pty = false;
  long boot_ms = 100;
  for (int i = 1; i < argc; i++) {
    if (!strcmp(argv[i], "--pty")) use_pty = true;
    else if (!strcmp(argv[i], "--trace")) g_trace = true;
    else if (!strcmp(argv[i], "--boot-ms") && i + 1 < argc) boot_ms = atol(argv[++i]);
    else {
      fprintf(stderr, "usage: %s [--pty] [--boot-ms N] [--trace]\n", argv[0]);
      return 2;
    }
  }
  signal(SIGPIPE, SIG_IGN);
  if (!use_pty) {
    setup();
    for (;;) {
      loop();
      if (!pump(1)) {
        while (g_wire_len || g_rx_len) {  // answer what arrived before the end of input
          usleep(1000);
          uart_receive();
          loop();
        }
        return 0;
      }
    }
  }
  int master = posix_openpt(O_RDWR | O_NOCTTY);
  if (master < 0 || grantpt(master) || unlockpt(master)) {
    perror("pty");
    return 1;
  }
  // Open and close the slave once: only after a close does the master report a hang-up, which is
  // how we see the host's open (a never-opened slave looks "open" to poll()).
  int slave = open(ptsname(master), O_RDWR | O_NOCTTY);
  if (slave < 0) {
    perror("pty slave");
    return 1;
  }
  close(slave);
  struct termios t;
  tcgetattr(master, &t);
  cfmakeraw(&t);
  tcsetattr(master, TCSANOW, &t);
  printf("PTY %s\n", ptsname(master));
  fflush(stdout);
  g_in = g_out = master;
  bool booted = false;
  for (;;) {
    // Wait for the host to open the port (until then the master reports a hang-up); a board
    // left running by a host that closed the port keeps running, e.g. finishes a slow homing move.
    for (;;) {
      struct pollfd p = {master, POLLIN, 0};
      poll(&p, 1, 1);
      if (!(p.revents & POLLHUP)) break;
      if (booted) loop();
      usleep(1000);
    }
    // The bootloader's time: what the host sends now is lost.
    unsigned long until = millis() + (unsigned long)boot_ms;
    while (millis() < until) {
      pump(1);
      g_rx_len = g_wire_len = 0;
    }
    power_on_reset();
    setup();
    booted = true;
    while (pump(1)) loop();
  }
}

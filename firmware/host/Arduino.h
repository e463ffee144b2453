// Host shim of the Arduino core calls the reference firmware uses (Serial, millis, delay).
// Enough to compile the sketch with g++ and run it on a pty; not a general Arduino emulator.
#pragma once

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef uint8_t byte;
typedef bool boolean;

unsigned long millis();
void delay(unsigned long ms);

class HardwareSerial {
 public:
  void begin(unsigned long baud);
  int available();
  int read();
  size_t write(uint8_t b);
  size_t print(const char *s);
  size_t print(long v);
  size_t println(const char *s);
  size_t println(long v);
  size_t println();
  void flush();
};

extern HardwareSerial Serial;

// Host shim of the Arduino Servo library: records the pulse each servo would be sent.
#pragma once

#include <stdint.h>

class Servo {
 public:
  Servo();
  ~Servo();
  uint8_t attach(int pin);
  uint8_t attach(int pin, int min_us, int max_us);
  void detach();
  bool attached();
  void writeMicroseconds(int us);
  int readMicroseconds();

 private:
  int pin_ = -1;
  int min_us_ = 544;
  int max_us_ = 2400;
  int us_ = 1500;
  bool attached_ = false;
};

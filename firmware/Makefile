# Build the reference firmware's protocol logic for this machine (g++ and a shim of the Arduino
# calls), so tests can drive it over a pty. The sketch itself is flashed with the Arduino IDE or
# arduino-cli: arduino-cli compile -b arduino:avr:uno pantilt_ref && arduino-cli upload ...
CXX ?= g++
BUILD ?= build
CXXFLAGS ?= -std=c++17 -O2 -Wall -Wextra -Werror

SOURCES := pantilt_ref/pantilt_ref.ino host/arduino_shim.cpp host/Arduino.h host/Servo.h

.PHONY: all clean
all: $(BUILD)/pantilt_host

$(BUILD)/pantilt_host: $(SOURCES)
	@mkdir -p $(BUILD)
	$(CXX) $(CXXFLAGS) -Ihost -x c++ pantilt_ref/pantilt_ref.ino -x none host/arduino_shim.cpp -o $@

clean:
	rm -rf $(BUILD)

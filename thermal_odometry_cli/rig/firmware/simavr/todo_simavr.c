// todo_simavr: the servo controller's real firmware (an ATmega328P ELF or a
// bootloader's Intel HEX) run instruction by instruction in simavr, in real
// time (or `--speedup` times faster), with its UART on a pseudo-terminal and its
// servo pin watched. Built by `todo rig firmware --harness` against libsimavr;
// run by `todo rig sim --servo-firmware ELF`.
//
//   todo_simavr [--speedup S] [--reset-delay S] [--hex FILE.hex] [--link PATH] [FIRMWARE.elf]
//
// --hex loads an Intel HEX (a bootloader, or a program as avrdude uploads it)
// and resets to its lowest address. --reset-delay holds the AVR in its
// bootloader (the bytes the host sends are dropped) for that many wall seconds
// after the port appears, as a board that the host's opening of it reset.
//
// stdout, one line each (the host reads them):
//   uart PATH            the pty the AVR's USART0 is on (first line)
//   start T              the AVR's cycle 0 is T on CLOCK_MONOTONIC (s)
//   P CYCLE WIDTH T      a pulse on pin 9 (PB1, OC1A) rose at CYCLE, WIDTH cycles wide,
//                        when the wall clock (CLOCK_MONOTONIC) was T
//   lag SECONDS          the AVR is running behind the wall clock by this much
//
// The UART's wire is kept at its baud rate: a byte the host writes reaches the
// AVR's receiver one frame time (10 bits at the rate the firmware set) after
// the last, as on a real line.
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_ioport.h>
#include <simavr/avr_timer.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_core.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

#define F_CPU 16000000UL
#define BAUD 115200UL

static avr_t *avr;
static int master = -1;
static volatile sig_atomic_t stopping = 0;
static uint32_t ocr_written = 0;
static int ocr_seen = 0;
static int high = 0;
static avr_cycle_count_t next_rx = 0;  // when the wire may deliver the next byte
static unsigned char inbuf[4096];
static size_t in_len = 0, in_pos = 0;

// simavr's own sleep waits on the wall clock; the pacing loop below does that
static void no_sleep(avr_t *a, avr_cycle_count_t how_long) { (void)a; (void)how_long; }

static void on_stop(int sig) { (void)sig; stopping = 1; }


static void uart_out(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)param;
  unsigned char c = (unsigned char)value;
  while (write(master, &c, 1) < 0 && errno == EAGAIN) usleep(100);  // the host is slow: wait
}

static double wall(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

// The pulse width is OCR1A's: Timer1 (prescaler 8) holds pin 9 high for OCR1A + 1
// ticks from BOTTOM, with the OCR1A value latched at BOTTOM (double buffering, as
// the datasheet says for fast PWM). simavr 1.6 sets the pin at BOTTOM but keeps
// the compare match where it was when the mode was set, so the falling edge is not
// used: each rising edge is reported with the width of the OCR1A value then.
static void ocr1a(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)param;
  ocr_written = value;
  ocr_seen = 1;
}

static void pin9(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)param;
  if (value && !high && ocr_seen) {
    printf("P %llu %llu %.6f\n", (unsigned long long)avr->cycle,
           (unsigned long long)(ocr_written + 1) * 8, wall());
  }
  high = value != 0;
}

static int open_pty(const char *link) {
  int fd = posix_openpt(O_RDWR | O_NOCTTY);
  if (fd < 0 || grantpt(fd) || unlockpt(fd)) return -1;
  struct termios t;
  int slave = open(ptsname(fd), O_RDWR | O_NOCTTY);
  if (slave >= 0 && tcgetattr(slave, &t) == 0) {  // raw bytes both ways, as a USB serial port
    cfmakeraw(&t);
    cfsetspeed(&t, B115200);
    tcsetattr(slave, TCSANOW, &t);
  }
  if (slave >= 0) close(slave);
  fcntl(fd, F_SETFL, O_NONBLOCK);
  const char *name = ptsname(fd);
  if (link) {
    unlink(link);
    if (symlink(name, link)) return -1;
    name = link;
  }
  printf("uart %s\n", name);
  return fd;
}

static void feed_uart(void) {
  if (in_pos == in_len) {
    ssize_t n = read(master, inbuf, sizeof inbuf);
    if (n <= 0) return;
    in_len = (size_t)n;
    in_pos = 0;
  }
  // one byte per frame time of the wire (start, 8 data, stop bits)
  avr_cycle_count_t frame = F_CPU * 10 / BAUD;
  while (in_pos < in_len && avr->cycle >= next_rx) {
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT), inbuf[in_pos++]);
    next_rx = (next_rx > avr->cycle ? next_rx : avr->cycle) + frame;
  }
}

// An Intel HEX in the flash, and a reset to its lowest address: a bootloader at
// the top (BOOTRST set), or a program at 0; the stack pointer at the end of RAM, as
// after a hardware reset (a bootloader does not set it). Intel HEX records 00 (data),
// 01 (end), 02/04 (segment/linear base) are read; 03/05 (start address) and data
// past the flash are skipped (simavr's own reader refuses the .hex optiboot ships).
static int load_hex(const char *path) {
  FILE *f = fopen(path, "r");
  if (!f) return -1;
  char rec[600];
  uint32_t base = 0, start = avr->flashend + 1;
  while (fgets(rec, sizeof rec, f)) {
    unsigned n, addr, type, byte, sum = 0;
    if (rec[0] != ':' || sscanf(rec + 1, "%2x%4x%2x", &n, &addr, &type) != 3) continue;
    uint8_t data[256];
    for (unsigned i = 0; i < n + 4 + 1; i++) {  // count, address (2), type, data, checksum
      if (sscanf(rec + 1 + 2 * i, "%2x", &byte) != 1) { fclose(f); return -1; }
      sum += byte;
      if (i >= 4 && i < n + 4) data[i - 4] = (uint8_t)byte;
    }
    if (sum & 0xff) { fclose(f); return -1; }  // a corrupt record
    if (type == 1) break;
    if (type == 2) base = ((data[0] << 8) | data[1]) << 4;
    if (type == 4) base = ((data[0] << 8) | data[1]) << 16;
    if (type != 0) continue;
    if (base + addr + n > avr->flashend + 1) continue;  // past the flash (optiboot's has some)
    memcpy(avr->flash + base + addr, data, n);
    if (base + addr < start) start = base + addr;
  }
  fclose(f);
  if (start > avr->flashend) return -1;
  avr->reset_pc = start;
  avr_reset(avr);
  _avr_sp_set(avr, avr->ramend);
  return 0;
}

int main(int argc, char **argv) {
  double speedup = 1.0, reset_delay = 0.0;
  const char *hex = NULL, *elf = NULL, *link = NULL;
  for (int i = 1; i < argc; i++) {
    if (!strcmp(argv[i], "--speedup") && i + 1 < argc) speedup = atof(argv[++i]);
    else if (!strcmp(argv[i], "--reset-delay") && i + 1 < argc) reset_delay = atof(argv[++i]);
    else if (!strcmp(argv[i], "--hex") && i + 1 < argc) hex = argv[++i];
    else if (!strcmp(argv[i], "--link") && i + 1 < argc) link = argv[++i];
    else if (argv[i][0] != '-') elf = argv[i];
    else { fprintf(stderr, "usage: todo_simavr [--speedup S] [--reset-delay S] [--hex HEX] [--link PATH] [ELF]\n"); return 2; }
  }
  if ((!elf && !hex) || !(speedup > 0)) { fprintf(stderr, "todo_simavr: nothing to run\n"); return 2; }
  setvbuf(stdout, NULL, _IOLBF, 0);
  elf_firmware_t f;
  memset(&f, 0, sizeof f);
  if (elf && elf_read_firmware(elf, &f)) { fprintf(stderr, "todo_simavr: cannot read %s\n", elf); return 1; }
  avr = avr_make_mcu_by_name("atmega328p");
  if (!avr) { fprintf(stderr, "todo_simavr: simavr has no atmega328p\n"); return 1; }
  avr_init(avr);
  avr->log = LOG_ERROR;
  avr->sleep = no_sleep;
  f.frequency = F_CPU;
  if (elf) avr_load_firmware(avr, &f);
  avr->frequency = F_CPU;
  if (hex && load_hex(hex)) { fprintf(stderr, "todo_simavr: cannot read %s\n", hex); return 1; }
  uint32_t flags = 0;  // no echo of the UART on simavr's own stdout, no sleeping in its polls
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1), pin9, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TIMER_GETIRQ('1'), TIMER_IRQ_OUT_PWM0), ocr1a, NULL);
  master = open_pty(link);
  if (master < 0) { perror("todo_simavr: pty"); return 1; }
  signal(SIGINT, on_stop);
  signal(SIGTERM, on_stop);
  // An Uno or a Nano resets when the host opens its port and sits in its bootloader
  // for a while, which ignores what is not its own protocol: so many seconds of it.
  double booting = wall() + reset_delay;
  while (!stopping && wall() < booting) {
    unsigned char junk[256];
    while (read(master, junk, sizeof junk) > 0) {
    }
    usleep(1000);
  }
  double t0 = wall(), last_lag = 0;
  printf("start %.6f\n", t0);
  const double per_s = F_CPU * speedup;  // AVR cycles per wall second
  while (!stopping) {
    avr_cycle_count_t until = avr->cycle + 1600;  // 100 us of AVR time per slice
    while (avr->cycle < until) {
      int state = avr_run(avr);
      if (state == cpu_Done || state == cpu_Crashed) {
        fprintf(stderr, "todo_simavr: the AVR %s at pc 0x%x\n", state == cpu_Done ? "stopped" : "crashed", avr->pc);
        return 1;
      }
    }
    feed_uart();
    double ahead = avr->cycle / per_s - (wall() - t0);
    if (ahead > 0.0005) usleep((useconds_t)(ahead * 1e6));
    else if (-ahead > last_lag + 0.05) { last_lag = -ahead; printf("lag %.3f\n", last_lag); }
  }
  if (link) unlink(link);
  fprintf(stderr, "todo_simavr: %.3f s of AVR time in %.3f s\n", avr->cycle / (double)F_CPU, wall() - t0);
  return 0;
}

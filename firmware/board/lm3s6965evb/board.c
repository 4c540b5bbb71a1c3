/*
 * board.c -- the Stellaris LM3S6965 (the lm3s6965evb under QEMU) as a rig's microcontroller board:
 * app/board.h and core/hal.h implemented.
 *
 *   UART0   the host link: the project's serial framing (firmware/codec), as drivers/serial_framing.py
 *   UART1   the plant link (plant_link.h): what timers and PWM give a real board
 *   Timer0A the sample instants: 32-bit periodic at the sample period, an interrupt at each
 *   SysTick free-running (24 bits at 50 MHz, a wrap every 335 ms, no interrupt): the time, read by the
 *           timer's interrupt
 *
 * The clock (docs/firmware.md, "The PIL board").  Instant n is n sample periods after the timer's start,
 * on the timer's deadlines (a periodic timer reloads from its previous deadline, not from when its
 * interrupt was served).  Its interrupt does not count them one by one: a time-out flag that is already
 * set when the next deadline passes stays one flag, so an interrupt taken late can stand for several
 * instants, and QEMU can raise one for an instant already counted (its I/O thread runs the timer's
 * deadline after the vCPU has read the time past it).  So the interrupt reads SysTick and counts the
 * whole periods since the last instant it counted: `lead` (SysTick cycles from that instant to the
 * interrupt's own reading, `latch`) carries the phase from one interrupt to the next, and an interrupt
 * counts zero, one or several instants.  SysTick counts the processor clock, computed in QEMU from its
 * virtual clock when read, and its wraps fall on their deadlines too: the count is the time elapsed,
 * whole periods of it, and cannot drift from it; exact as long as the interrupt runs at least once a
 * SysTick wrap (335 ms).  The microseconds within a sample are the same measure, clamped below one
 * period.  The timer's current count (TAR) would serve on silicon, but QEMU 7.2 does not model reading
 * it.
 *
 * The board's state is one file-scope struct: the interrupt handlers have no other way to reach
 * their UART, and nothing outside this file touches it.
 *
 * hal_read_encoders() is the PIL exchange: the PlantSample (the voltages the "PWM registers"
 * held over the period that just ended) goes out, then the loop sleeps until the PlantEncoders
 * answer for this sample arrives or the next tick comes, whichever is first: no answer by the
 * next sample is a reading that is not fresh (a real board's encoder interface that did not
 * respond), never a wait that makes the rig late.
 */
#include <stddef.h>
#include <string.h>

#include "board.h"
#include "board_lm3s.h"
#include "cpu.h"
#include "hal.h"
#include "heli_framing.h"
#include "pl011_uart.h"
#include "plant_link.h"
#include "regs.h"

#define HOST_RX_SIZE  1024u   /* 68 wire frames: a sample's exchange never overruns it */
#define HOST_TX_SIZE  1024u
#define PLANT_RX_SIZE 128u
#define PLANT_TX_SIZE 64u
#define UART_IBRD_1M  3u      /* 1 Mbaud at 50 MHz: 50 MHz / (16 x 1 Mbaud) = 3 + 8/64 (QEMU does not pace the line) */
#define UART_FBRD_1M  8u
#define CYCLES_PER_US (LM3S_SYSCLK_HZ / 1000000u)
#define MAX_PERIOD_CYCLES (SYST_MASK / 2u)   /* an interrupt-to-interrupt span SysTick can measure, with room */
#define PLANT_GIVE_UP 8u      /* samples a PlantSample may stay unanswered before it is given up */
#define HOST_BYTES_PER_CALL 64u   /* four wire frames */

static struct {
    uint32_t period_us;
    uint32_t period_cycles;       /* processor (and SysTick) cycles a sample period */
    volatile uint32_t ticks;      /* sample instants since power-on (the timer's interrupt only) */
    volatile uint32_t latch;      /* SysTick when the timer's interrupt last ran */
    volatile uint32_t lead;       /* cycles from the last counted instant to latch (< period_cycles) */
    pl011_uart host, plant;
    uint8_t host_rx[HOST_RX_SIZE], host_tx[HOST_TX_SIZE];
    uint8_t plant_rx[PLANT_RX_SIZE], plant_tx[PLANT_TX_SIZE];
    heli_frame_decoder host_dec;
    plant_decoder plant_dec;
    uint32_t host_rejected_seen;
    int32_t motor_mv[2];          /* the "PWM registers": what the amplifiers get until changed */
    board_sample_info info;       /* the sample being read */
    uint8_t prev_stale;
    uint8_t have_counts;
    uint16_t raw[3];              /* the last 16-bit counts the plant sent */
    int32_t counts[3];            /* the same, unwrapped to 32 bits (travel wraps on the wire) */
    uint32_t stale_answers;       /* plant answers for a sample already given up on */
    uint16_t outstanding;         /* the PlantSample not answered yet */
    uint8_t have_outstanding;
    uint32_t skipped_requests;    /* samples that sent no PlantSample (one still outstanding) */
} B;

/* Wait for an interrupt, called with interrupts masked.  BOARD_SPIN (a build option) polls instead:
   a halted vCPU costs QEMU a thread wake-up per interrupt, a spinning one a host core. */
static void board_sleep(void)
{
#ifdef BOARD_SPIN
    cpu_irq_enable();
    cpu_irq_disable();
#else
    cpu_wfi();
#endif
}

/* --- interrupts -------------------------------------------------------------------------- */
void Timer0A_Handler(void)
{
    const uint32_t now = SYST_CVR;
    uint32_t since, n;
    if ((TIMER_MIS(TIMER0_BASE) & TIMER_TATO) == 0u)
        return;                               /* not a time-out (the last one's clear came late) */
    TIMER_ICR(TIMER0_BASE) = TIMER_TATO;      /* (a clear that lands after the return re-enters: MIS is 0) */
    /* SysTick counts down: the cycles since the last counted instant, and the whole periods in them */
    since = B.lead + ((B.latch - now) & SYST_MASK);
    n = since / B.period_cycles;
    B.lead = since - n * B.period_cycles;
    B.latch = now;
    B.ticks += n;
}

void UART0_Handler(void) { pl011_isr(&B.host); }
void UART1_Handler(void) { pl011_isr(&B.plant); }

/* --- power-on ------------------------------------------------------------------------------ */
/* 50 MHz from the PLL, as the data sheet sets it: bypass the PLL and the divider, power the PLL up on
   the 8 MHz crystal, set the divider, wait for the lock, then switch over.  (QEMU derives the clock
   from SYSDIV alone: 200 MHz / (SYSDIV + 1); the PLL's lock is its RIS bit on powering up.) */
static void clock_init(void)
{
    uint32_t rcc = SYSCTL_RCC;
    uint32_t spin;
    rcc = (rcc | RCC_BYPASS) & ~RCC_USESYSDIV;
    SYSCTL_RCC = rcc;
    SYSCTL_MISC = SYSCTL_RIS_PLLLRIS;
    rcc &= ~(RCC_XTAL_MASK | RCC_OSCSRC_MASK | RCC_MOSCDIS | RCC_PWRDN | RCC_OEN);
    rcc |= RCC_XTAL_8MHZ;
    SYSCTL_RCC = rcc;
    rcc = (rcc & ~RCC_SYSDIV_MASK) | (LM3S_SYSDIV << RCC_SYSDIV_SHIFT) | RCC_USESYSDIV;
    SYSCTL_RCC = rcc;
    for (spin = 0; spin < 100000u && (SYSCTL_RIS & SYSCTL_RIS_PLLLRIS) == 0u; spin++) {
    }
    SYSCTL_RCC = rcc & ~RCC_BYPASS;
}

int board_init(uint32_t sample_period_us)
{
    if (sample_period_us == 0u || sample_period_us > MAX_PERIOD_CYCLES / CYCLES_PER_US)
        return -1;
    clock_init();
    SYSCTL_RCGC1 |= RCGC1_UART0 | RCGC1_UART1 | RCGC1_TIMER0;
    SYSCTL_RCGC2 |= RCGC2_GPIOA | RCGC2_GPIOD;
    (void)SYSCTL_RCGC2;                           /* a few cycles before the peripherals answer */
    GPIO_AFSEL(GPIOA_BASE) |= 0x03u;              /* PA0 U0Rx, PA1 U0Tx */
    GPIO_DEN(GPIOA_BASE) |= 0x03u;
    GPIO_AFSEL(GPIOD_BASE) |= 0x0Cu;              /* PD2 U1Rx, PD3 U1Tx */
    GPIO_DEN(GPIOD_BASE) |= 0x0Cu;

    B.period_us = sample_period_us;
    B.period_cycles = sample_period_us * CYCLES_PER_US;
    B.ticks = 0;
    B.lead = 0;
    pl011_init(&B.host, UART0_BASE, UART_IBRD_1M, UART_FBRD_1M, B.host_rx, HOST_RX_SIZE, B.host_tx,
               HOST_TX_SIZE);
    pl011_init(&B.plant, UART1_BASE, UART_IBRD_1M, UART_FBRD_1M, B.plant_rx, PLANT_RX_SIZE, B.plant_tx,
               PLANT_TX_SIZE);
    heli_frame_decoder_init(&B.host_dec);
    plant_decoder_init(&B.plant_dec);
    B.motor_mv[0] = B.motor_mv[1] = 0;

    SYST_RVR = SYST_MASK;
    SYST_CVR = 0;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_ENABLE;

    /* QEMU's model times a period as TAILR cycles (the silicon as TAILR + 1: a port to the part
       itself writes period_cycles - 1, or reads TAR instead of SysTick) */
    TIMER_CTL(TIMER0_BASE) = 0;
    TIMER_CFG(TIMER0_BASE) = TIMER_CFG_32BIT;
    TIMER_TAMR(TIMER0_BASE) = TIMER_TAMR_PERIODIC;
    TIMER_TAILR(TIMER0_BASE) = B.period_cycles;
    TIMER_ICR(TIMER0_BASE) = TIMER_TATO;
    TIMER_IMR(TIMER0_BASE) = TIMER_TATO;
    /* one priority for everything: no handler preempts another (the rings and the clock assume it) */
    NVIC_IPR(IRQ_UART0) = NVIC_IPR(IRQ_UART1) = NVIC_IPR(IRQ_TIMER0A) = 0x80u;
    NVIC_ISER0 = (1u << IRQ_UART0) | (1u << IRQ_UART1) | (1u << IRQ_TIMER0A);
    /* instant 0 is the timer's start: SysTick read just before it, so that SysTick's instants fall a
       few cycles before the timer's deadlines and the interrupt of each finds it counted */
    B.latch = SYST_CVR;
    TIMER_CTL(TIMER0_BASE) = TIMER_CTL_TAEN;
    return 0;
}

/* --- board.h ------------------------------------------------------------------------------ */
uint32_t board_ticks(void) { return B.ticks; }

int board_host_frame(heli_fw_frame *f)
{
    /* at most HOST_BYTES_PER_CALL bytes a call: a line flooded with bytes that make no frame must not
       keep the loop from the next sample (what is left waits in the ring; board_idle sees it) */
    uint8_t c;
    unsigned n = 0;
    while (n++ < HOST_BYTES_PER_CALL && pl011_read(&B.host, &c, 1u)) {
        if (heli_frame_decoder_feed(&B.host_dec, c, &f->id, f->data, &f->len))
            return 1;
    }
    return 0;
}

uint32_t board_host_rejected(void)
{
    const uint32_t now = B.host_dec.stats.rejected_frames;
    const uint32_t n = now - B.host_rejected_seen;
    B.host_rejected_seen = now;
    return n;
}

void board_sample_begin(const board_sample_info *info) { B.info = *info; }

void board_idle(uint32_t seen_ticks)
{
    pl011_pump(&B.host);
    pl011_pump(&B.plant);
    /* masked, look, then sleep: an interrupt between the look and the WFI still wakes it */
    cpu_irq_disable();
    if (B.ticks == seen_ticks && pl011_rx_pending(&B.host) == 0u)
        board_sleep();
    cpu_irq_enable();
}

/* --- hal.h ---------------------------------------------------------------------------------- */
uint32_t hal_time_us(void)
{
    uint32_t ticks, within;
    const uint32_t m = cpu_irq_save();        /* ticks, lead and latch from one interrupt */
    ticks = B.ticks;
    within = B.lead + ((B.latch - SYST_CVR) & SYST_MASK);
    cpu_irq_restore(m);
    if (within >= B.period_cycles)
        within = B.period_cycles - 1u;        /* the next instant has passed; its interrupt is pending */
    return ticks * B.period_us + within / CYCLES_PER_US;
}

void hal_set_motors_mv(int32_t front_mv, int32_t back_mv)
{
    B.motor_mv[0] = front_mv;
    B.motor_mv[1] = back_mv;
}

void hal_read_current_ma(int32_t ma[2])
{
    ma[0] = ma[1] = 0;        /* no current sense on the plant link */
}

void hal_send_frame(const heli_fw_frame *frame)
{
    uint8_t wire[HELI_FRAME_MAX_WIRE];
    const size_t n = heli_frame_encode(frame->id, frame->data, frame->len, wire);
    (void)pl011_write(&B.host, wire, (uint16_t)n);   /* dropped whole when the host does not read */
}

static uint8_t plant_state(void)
{
    uint8_t s = (uint8_t)(B.info.armed ? PLANT_STATE_ARMED : 0u);
    s |= (uint8_t)(((uint32_t)B.info.fault << PLANT_STATE_FAULT_SHIFT) & PLANT_STATE_FAULT_MASK);
    if (B.prev_stale)
        s |= PLANT_STATE_PREV_STALE;
    if (B.info.late)
        s |= PLANT_STATE_LATE;
    return s;
}

static void plant_send(uint16_t sample, int32_t front_mv, int32_t back_mv, uint8_t seq, uint8_t state)
{
    uint8_t payload[PLANT_LEN];
    uint8_t wire[HELI_FRAME_MAX_WIRE];
    size_t n;
    plant_sample_pack(payload, sample, front_mv, back_mv, seq, state);
    n = heli_frame_encode(PLANT_ID_SAMPLE, payload, PLANT_LEN, wire);
    (void)pl011_write(&B.plant, wire, (uint16_t)n);
}

/* Take the plant's answers received so far: 1 when the one for `sample` was among them (its counts
   into B.counts).  Any answer clears the request outstanding (the plant has answered it or a
   later one), so the next sample may send again. */
static int plant_answers(uint16_t sample)
{
    uint8_t c;
    int16_t raw[3];
    uint16_t answered;
    unsigned i;
    int got = 0;
    while (pl011_read(&B.plant, &c, 1u)) {
        if (!plant_decoder_feed(&B.plant_dec, c, raw, &answered))
            continue;
        if (answered == B.outstanding)
            B.have_outstanding = 0;
        if (answered != sample) {
            B.stale_answers++;            /* an answer to a sample already given up on */
            continue;
        }
        for (i = 0; i < 3u; i++) {
            /* 16-bit counters on the wire, 32-bit to the core: extend by the (wrap-safe) change */
            B.counts[i] = B.have_counts ? B.counts[i] + (int16_t)(uint16_t)((uint16_t)raw[i] - B.raw[i])
                                        : (int32_t)raw[i];
            B.raw[i] = (uint16_t)raw[i];
        }
        B.have_counts = 1;
        got = 1;
    }
    return got;
}

/*
 * The PIL exchange.  At most one PlantSample is outstanding: while the plant has not answered the
 * last one (a line held up on a loaded machine can take longer than a period to carry an answer), no
 * new one is sent and the sample is not fresh; the plant steps over the skipped sample numbers with
 * the voltages of the next PlantSample, so its time stays the firmware's.  Without that throttle a
 * single late answer leaves every later one a period late, for good (the line carries one answer a
 * period).  A request unanswered for PLANT_GIVE_UP samples is given up (a plant that went away, or
 * came back).
 */
int hal_read_encoders(int32_t counts[3])
{
    const uint16_t sample = (uint16_t)B.info.sample;
    const uint32_t start = board_ticks();
    int got = plant_answers(sample);   /* clears what the plant answered since the last sample */
    if (B.have_outstanding && (uint16_t)(sample - B.outstanding) > PLANT_GIVE_UP)
        B.have_outstanding = 0;
    if (!B.have_outstanding) {
        plant_send(sample, B.motor_mv[0], B.motor_mv[1], (uint8_t)B.info.applied_seq, plant_state());
        B.outstanding = sample;
        B.have_outstanding = 1;
        for (;;) {
            pl011_pump(&B.plant);
            pl011_pump(&B.host);
            if (plant_answers(sample)) {
                got = 1;
                break;
            }
            /* the next tick came: this sample's answer is too late to be this sample's */
            if (board_ticks() != start)
                break;
            cpu_irq_disable();
            if (pl011_rx_pending(&B.plant) == 0u && B.ticks == start)
                board_sleep();
            cpu_irq_enable();
        }
    } else {
        B.skipped_requests++;
    }
    B.prev_stale = (uint8_t)!got;
    counts[0] = B.counts[0];
    counts[1] = B.counts[1];
    counts[2] = B.counts[2];
    return got;
}

/* --- the safe stop ------------------------------------------------------------------------- */
void board_fault(uint8_t why)
{
    uint8_t payload[PLANT_LEN];
    uint8_t wire[HELI_FRAME_MAX_WIRE];
    size_t n, i;
    uint32_t spin;
    cpu_irq_disable();
    B.motor_mv[0] = B.motor_mv[1] = 0;
    /* tell the plant, polling the line (the interrupts and rings may be what failed) */
    plant_sample_pack(payload, (uint16_t)B.info.sample, 0, 0, (uint8_t)B.info.applied_seq,
                      (uint8_t)(PLANT_FAULT_BOARD << PLANT_STATE_FAULT_SHIFT));
    n = heli_frame_encode(PLANT_ID_SAMPLE, payload, PLANT_LEN, wire);
    for (i = 0; i < n; i++) {
        for (spin = 0; spin < 100000u && (UART_FR(UART1_BASE) & UART_FR_TXFF); spin++) {
        }
        UART_DR(UART1_BASE) = wire[i];
    }
    (void)why;
    for (;;)
        cpu_wfi();
}

void board_halt(uint8_t why) { board_fault(why); }

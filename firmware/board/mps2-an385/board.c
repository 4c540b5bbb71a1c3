/*
 * board.c -- the MPS2 AN385 board under QEMU as a rig's microcontroller board: app/board.h and
 * core/hal.h implemented.
 *
 *   UART0   the host link: the project's serial framing (firmware/codec), as drivers/serial_framing.py
 *   UART1   the plant link (plant_link.h): what timers and PWM give a real board
 *   time    the FPGA's 25 MHz counter: the sample count is the periods it has counted since power-on
 *   SysTick the wake-up, programmed for each next sample instant (it only wakes the loop)
 *
 * Why not count SysTick interrupts: QEMU's SysTick reloads from the moment its callback runs, so a
 * tick delivered late (the emulator held off the CPU) shortens the emulated time by its lateness --
 * measured 0.5-1.7 s lost over a 30 s flight at 200 Hz on a loaded machine, a plant running slower
 * than the host's clock.  A real board's timer does not drift; the FPGA counter stands for it.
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
#include "board_mps2.h"
#include "cmsdk_uart.h"
#include "cpu.h"
#include "hal.h"
#include "heli_framing.h"
#include "plant_link.h"
#include "regs.h"

#define HOST_RX_SIZE  1024u   /* 68 wire frames: a sample's exchange never overruns it */
#define HOST_TX_SIZE  1024u
#define PLANT_RX_SIZE 128u
#define PLANT_TX_SIZE 64u
#define HOST_BAUDDIV  25u     /* 1 Mbaud at 25 MHz (QEMU does not pace the line) */
#define PLANT_BAUDDIV 25u
#define US_PER_CYCLE_DIV (MPS2_SYSCLK_HZ / 1000000u)
#define PLANT_GIVE_UP 8u
#define HOST_BYTES_PER_CALL 64u   /* four wire frames */      /* samples a PlantSample may stay unanswered before it is given up */

static struct {
    uint32_t period_us;
    uint32_t period_cycles;       /* counter cycles a sample period */
    uint32_t cnt_last;            /* the counter when last read */
    uint32_t since_tick;          /* counter cycles since the last sample instant (< period_cycles) */
    uint32_t ticks;               /* sample instants since power-on */
    uint32_t wake_tick;           /* ticks when SysTick was last set for the next instant */
    uint8_t have_wake;
    cmsdk_uart host, plant;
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
/* A wake-up only (the time is the counter's): programmed for the next sample instant, it goes on
   firing a period apart from there until the loop sets it again. */
void SysTick_Handler(void) { SYST_RVR = B.period_cycles - 1u; }
void UART0_RX_Handler(void) { cmsdk_uart_rx_isr(&B.host); }
void UART0_TX_Handler(void) { cmsdk_uart_tx_isr(&B.host); }
void UART1_RX_Handler(void) { cmsdk_uart_rx_isr(&B.plant); }
void UART1_TX_Handler(void) { cmsdk_uart_tx_isr(&B.plant); }

/* --- board.h ------------------------------------------------------------------------------ */
int board_init(uint32_t sample_period_us)
{
    if (sample_period_us == 0u || sample_period_us > 0xFFFFFFu / US_PER_CYCLE_DIV)
        return -1;                               /* SysTick's reload is 24 bits */
    B.period_us = sample_period_us;
    B.period_cycles = sample_period_us * US_PER_CYCLE_DIV;
    B.ticks = 0;
    B.since_tick = 0;
    B.cnt_last = FPGAIO_COUNTER;
    cmsdk_uart_init(&B.host, UART0_BASE, HOST_BAUDDIV, B.host_rx, HOST_RX_SIZE, B.host_tx, HOST_TX_SIZE);
    cmsdk_uart_init(&B.plant, UART1_BASE, PLANT_BAUDDIV, B.plant_rx, PLANT_RX_SIZE, B.plant_tx,
                    PLANT_TX_SIZE);
    heli_frame_decoder_init(&B.host_dec);
    plant_decoder_init(&B.plant_dec);
    B.motor_mv[0] = B.motor_mv[1] = 0;
    /* one priority for everything: no handler preempts another (the rings assume it) */
    NVIC_IPR(IRQ_UART0_RX) = NVIC_IPR(IRQ_UART0_TX) = 0x80u;
    NVIC_IPR(IRQ_UART1_RX) = NVIC_IPR(IRQ_UART1_TX) = 0x80u;
    SCB_SHPR3 = (SCB_SHPR3 & 0x00FFFFFFu) | (0x80u << 24);
    NVIC_ISER0 = (1u << IRQ_UART0_RX) | (1u << IRQ_UART0_TX) | (1u << IRQ_UART1_RX) | (1u << IRQ_UART1_TX);
    SYST_RVR = B.period_cycles - 1u;
    SYST_CVR = 0;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
    return 0;
}

/* Bring ticks and since_tick up to the counter (the main loop only: no interrupt touches them). */
static void clock_update(void)
{
    const uint32_t c = FPGAIO_COUNTER;
    B.since_tick += c - B.cnt_last;              /* wrap-safe: read far more often than every 171 s */
    B.cnt_last = c;
    while (B.since_tick >= B.period_cycles) {
        B.since_tick -= B.period_cycles;
        B.ticks++;
    }
}

/* SysTick to fire at the next sample instant (at least 10 us ahead: QEMU needs a reload > 0), once a
   sample: reprogramming it costs the emulator a timer update, and after it fires it keeps its period. */
static void wakeup_at_next_tick(void)
{
    uint32_t left;
    if (B.have_wake && B.wake_tick == B.ticks)
        return;
    B.wake_tick = B.ticks;
    B.have_wake = 1;
    left = B.period_cycles - B.since_tick;
    if (left < 250u)
        left = 250u;
    SYST_RVR = left - 1u;
    SYST_CVR = 0;             /* restarts the count from the new reload */
}

uint32_t board_ticks(void)
{
    clock_update();
    return B.ticks;
}

int board_host_frame(heli_fw_frame *f)
{
    /* at most HOST_BYTES_PER_CALL bytes a call: a line flooded with bytes that make no frame must not
       keep the loop from the next sample (what is left waits in the ring; board_idle sees it) */
    uint8_t c;
    unsigned n = 0;
    while (n++ < HOST_BYTES_PER_CALL && cmsdk_uart_read(&B.host, &c, 1u)) {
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
    cmsdk_uart_pump(&B.host);
    cmsdk_uart_pump(&B.plant);
    /* masked, look, then sleep: an interrupt between the look and the WFI still wakes it */
    clock_update();
    if (B.ticks != seen_ticks)
        return;
    wakeup_at_next_tick();
    cpu_irq_disable();
    if (cmsdk_uart_rx_pending(&B.host) == 0u)
        board_sleep();
    cpu_irq_enable();
}

/* --- hal.h ---------------------------------------------------------------------------------- */
uint32_t hal_time_us(void)
{
    clock_update();
    return B.ticks * B.period_us + B.since_tick / US_PER_CYCLE_DIV;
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
    (void)cmsdk_uart_write(&B.host, wire, (uint16_t)n);   /* dropped whole when the host does not read */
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
    (void)cmsdk_uart_write(&B.plant, wire, (uint16_t)n);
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
    while (cmsdk_uart_read(&B.plant, &c, 1u)) {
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
 * last one (an emulated UART that moves a byte per thread hand-off can take longer than a period
 * to carry an answer), no new one is sent and the sample is not fresh; the plant steps over the
 * skipped sample numbers with the voltages of the next PlantSample, so its time stays the
 * firmware's.  Without that throttle a single late answer leaves every later one a period late,
 * for good (the line carries one answer a period at best).  A request unanswered for
 * PLANT_GIVE_UP samples is given up (a plant that went away, or came back).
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
            cmsdk_uart_pump(&B.plant);
            cmsdk_uart_pump(&B.host);
            if (plant_answers(sample)) {
                got = 1;
                break;
            }
            /* the next tick came: this sample's answer is too late to be this sample's */
            if (board_ticks() != start)
                break;
            wakeup_at_next_tick();
            cpu_irq_disable();
            if (cmsdk_uart_rx_pending(&B.plant) == 0u)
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
        for (spin = 0; spin < 100000u && (UART_STATE(UART1_BASE) & UART_STATE_TXFULL); spin++) {
        }
        UART_DATA(UART1_BASE) = wire[i];
    }
    (void)why;
    for (;;)
        cpu_wfi();
}

void board_halt(uint8_t why) { board_fault(why); }

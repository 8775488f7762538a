/* The board port: an STM32F405RG at 168 MHz (8 MHz crystal, PLL), pins in docs/firmware.md.
 *
 * Interrupts: TIM4 at FW_STEP_HZ (40 kHz, 25 us) is the step generator and runs the
 * ramps; it runs only while a motor moves. SysTick at TICK_HZ (4 kHz, 250 us) keeps the
 * microsecond clock and converts the gauge on each ADC tick (sample times on a 250 us
 * grid, the rate exact on average). USART1 receives by interrupt (RXNE, one byte per
 * interrupt); transmitting is polled from the main loop (TXE), which never waits.
 * Worst-case ISR times: docs/firmware.md.
 *
 * Under QEMU's netduinoplus2 machine there is no RCC and no GPIO block (reads return 0):
 * the port notices (RCC_CR reads 0, a GPIO mode register does not keep what was written)
 * and then takes QEMU's clocks (168 MHz core, 48 MHz timers), treats the inputs as idle
 * and reads the ADC without waiting for its end-of-conversion flag, which QEMU lacks. */
#include <stdbool.h>
#include <stdint.h>
#include "../core/device.h"
#include "../hal/hal.h"
#include "regs.h"

static fw_t g_fw;
#define TICK_HZ 4000u
static uint32_t g_core_hz = 16000000u, g_timer_hz = 16000000u;
static bool g_emulated;
static volatile uint32_t g_ticks;          /* SysTick periods since boot */
static uint32_t g_tick_cycles;
static volatile uint32_t g_adc_period_us = 1000u;
static uint32_t g_adc_next_us = 1000u;
static bool g_have_gpio;
static volatile uint32_t g_isr_max_cycles;

/* -- pins ------------------------------------------------------------------------------ */
/* steps and directions on GPIOC: STEP0 PC0 DIR0 PC1, STEP1 PC2 DIR1 PC3, STEP2 PC4 DIR2 PC5,
 * EN (active low) PC6, LED PC12. Inputs on GPIOB (pull-ups): DIAG PB0 PB1 PB10, nFAULT PB12
 * PB13 PB14, HOME PB3 PB4 PB5, MAX PB6 PB7 PB8, E-STOP PB9 (NC loop to ground: high when
 * pressed or cut). */
#define PIN(n) (1u << (n))

uint32_t hal_irq_save(void)
{
    uint32_t primask;
    __asm__ volatile("mrs %0, primask\n cpsid i" : "=r"(primask)::"memory");
    return primask;
}

void hal_irq_restore(uint32_t s)
{
    __asm__ volatile("msr primask, %0" ::"r"(s) : "memory");
}

uint32_t hal_micros(void)
{
    uint32_t s = hal_irq_save();
    uint32_t ticks = g_ticks, val = SYST_CVR;
    if (SCB_ICSR & ICSR_PENDSTSET) { /* wrapped since the ISR last ran */
        ticks++;
        val = SYST_CVR;
    }
    hal_irq_restore(s);
    uint32_t frac = (g_tick_cycles - 1u - val) / (g_core_hz / 1000000u);
    return ticks * (1000000u / TICK_HZ) + frac;
}

uint32_t hal_inputs(void)
{
    if (!g_have_gpio)
        return 0;
    uint32_t b = GPIO_IDR(GPIOB_BASE), in = 0;
    static const uint8_t diag[3] = {0, 1, 10}, nflt[3] = {12, 13, 14}, home[3] = {3, 4, 5}, max[3] = {6, 7, 8};
    for (int m = 0; m < 3; m++) {
        if (b & PIN(diag[m])) in |= HAL_IN_DIAG(m);
        if (!(b & PIN(nflt[m]))) in |= HAL_IN_DRVFAULT(m);
        if (b & PIN(home[m])) in |= HAL_IN_HOME(m);
        if (b & PIN(max[m])) in |= HAL_IN_MAX(m);
    }
    if (b & PIN(9))
        in |= HAL_IN_ESTOP;
    return in;
}

void hal_step(uint8_t m, int8_t dir)
{
    uint32_t step = PIN(2u * m), dirp = PIN(2u * m + 1u);
    GPIO_BSRR(GPIOC_BASE) = dir > 0 ? dirp : dirp << 16;
    /* DIR setup before the STEP edge: >= 20 ns (TMC2209); these stores take longer */
    GPIO_BSRR(GPIOC_BASE) = step;
    for (volatile int i = 0; i < 8; i++) { /* STEP high >= 100 ns */
    }
    GPIO_BSRR(GPIOC_BASE) = step << 16;
}

void hal_drivers_enable(bool on) { GPIO_BSRR(GPIOC_BASE) = on ? PIN(6) << 16 : PIN(6); }
void hal_adc_rate(uint32_t rate_hz) { g_adc_period_us = (1000000u + rate_hz / 2u) / rate_hz; }
void hal_uart_kick(void) {}
void hal_led(bool on)
{
    static int last = -1;
    if (last != (int)on) /* only on a change: every port write is a bus access */
        GPIO_BSRR(GPIOC_BASE) = on ? PIN(12) : PIN(12) << 16;
    last = (int)on;
}

/* -- interrupts ------------------------------------------------------------------------ */

void SysTick_Handler(void)
{
    uint32_t start = SYST_CVR;
    g_ticks++;
    uint32_t now = g_ticks * (1000000u / TICK_HZ);
    if ((int32_t)(now - g_adc_next_us) >= 0) {
        g_adc_next_us += g_adc_period_us;
        ADC_CR2 |= ADC_CR2_SWSTART;
        /* 4.6 us at 21 MHz: wait for it, bounded (QEMU has no EOC flag and converts at once) */
        for (uint32_t i = 0; !g_emulated && i < 400u && !(ADC_SR & ADC_SR_EOC); i++) {
        }
        fw_isr_adc(&g_fw, (uint16_t)(ADC_DR & 0xFFFu));
    }
    uint32_t end = SYST_CVR;
    uint32_t took = (start + g_tick_cycles - end) % g_tick_cycles; /* a down-counter */
    // cppcheck-suppress unsignedLessThanZero ; it takes the two reads of the volatile counter for one
    if (took > g_isr_max_cycles)
        g_isr_max_cycles = took;
}

void TIM4_IRQHandler(void)
{
    TIM_SR(TIM4_BASE) = 0; /* clear UIF */
    fw_isr_step(&g_fw);
}

void hal_step_timer(bool on)
{
    if (on) {
        TIM_CR1(TIM4_BASE) = 1u; /* CEN */
    } else {
        TIM_CR1(TIM4_BASE) = 0u;
    }
}

void USART1_IRQHandler(void)
{
    uint32_t sr = USART_SR(USART1_BASE);
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) /* reading DR clears both */
        fw_isr_uart_rx(&g_fw, (uint8_t)USART_DR(USART1_BASE));
}

/* -- bring-up -------------------------------------------------------------------------- */

static bool wait_set(const volatile uint32_t *reg, uint32_t bit)
{
    for (uint32_t i = 0; i < 100000u; i++)
        if (*reg & bit)
            return true;
    return false;
}

static void clocks(void)
{
    if (RCC_CR == 0u) { /* no RCC: QEMU's netduinoplus2 (168 MHz core, 48 MHz timers) */
        g_emulated = true;
        g_core_hz = 168000000u;
        g_timer_hz = 48000000u;
        return;
    }
    RCC_CR |= RCC_CR_HSEON;
    if (!wait_set(&RCC_CR, RCC_CR_HSERDY))
        return; /* no crystal: stay on the 16 MHz HSI (the link still works, slower ramps are not) */
    /* PLL: 8 MHz / M=8 x N=336 / P=2 = 168 MHz, / Q=7 = 48 MHz; source HSE */
    RCC_PLLCFGR = 8u | (336u << 6) | (1u << 22) | (7u << 24); /* P=2 is PLLP=0 */
    RCC_CR |= RCC_CR_PLLON;
    if (!wait_set(&RCC_CR, RCC_CR_PLLRDY))
        return;
    FLASH_ACR = 5u | (1u << 8) | (1u << 9) | (1u << 10); /* 5 wait states, prefetch, I/D cache */
    RCC_CFGR = (RCC_CFGR & ~0xFCF3u) | (5u << 10) | (4u << 13) | 2u; /* APB1 /4, APB2 /2, PLL */
    for (uint32_t i = 0; i < 100000u && ((RCC_CFGR >> 2) & 3u) != 2u; i++) {
    }
    if (((RCC_CFGR >> 2) & 3u) == 2u) {
        g_core_hz = 168000000u;
        g_timer_hz = 84000000u; /* APB1 42 MHz, timers x2 */
    }
}

static void pins(void)
{
    RCC_AHB1ENR |= 0x7u;              /* GPIOA, B, C */
    RCC_APB2ENR |= (1u << 4) | (1u << 8); /* USART1, ADC1 */
    /* PC0..PC6 outputs, PC12 output */
    GPIO_MODER(GPIOC_BASE) = (GPIO_MODER(GPIOC_BASE) & ~0x03003FFFu) | 0x01001555u;
    GPIO_OSPEEDR(GPIOC_BASE) |= 0x2AAAu;
    g_have_gpio = (GPIO_MODER(GPIOC_BASE) & 0x3FFFu) == 0x1555u;
    hal_drivers_enable(false);
    /* GPIOB inputs with pull-ups (PB0-PB10, PB12-PB14) */
    GPIO_MODER(GPIOB_BASE) &= ~0x3F3FFFFFu;
    GPIO_PUPDR(GPIOB_BASE) = (GPIO_PUPDR(GPIOB_BASE) & ~0x3F3FFFFFu) | 0x15155555u;
    /* PA0 analog (gauge), PA9/PA10 AF7 (USART1) */
    GPIO_MODER(GPIOA_BASE) = (GPIO_MODER(GPIOA_BASE) & ~(0x3u | (0xFu << 18))) | 0x3u | (0xAu << 18);
    GPIO_AFRH(GPIOA_BASE) = (GPIO_AFRH(GPIOA_BASE) & ~0xFF0u) | 0x770u;
}

static void uart(void)
{
    /* 921600 baud from APB2 = 84 MHz: 84e6 / 921600 = 91.15 -> 91 + 2/16 */
    USART_BRR(USART1_BASE) = (91u << 4) | 2u;
    USART_CR1(USART1_BASE) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    NVIC_IPR8(IRQ_USART1) = 0x40; /* above SysTick: a byte every 10.9 us must not wait 25 */
    NVIC_ISER(IRQ_USART1 / 32) = 1u << (IRQ_USART1 % 32);
}

static void adc(void)
{
    ADC_CCR = 1u << 16;       /* ADCCLK = APB2 / 4 = 21 MHz */
    ADC_SMPR2 = 4u;           /* channel 0: 84 cycles -> 4.6 us per conversion */
    ADC_SQR1 = 0;
    ADC_SQR3 = 0;             /* channel 0 (PA0) */
    ADC_CR2 = ADC_CR2_ADON;
}

static void step_timer(void)
{
    RCC_APB1ENR |= 1u << 2; /* TIM4 */
    TIM_PSC(TIM4_BASE) = 0;
    TIM_ARR(TIM4_BASE) = g_timer_hz / FW_STEP_HZ - 1u;
    TIM_EGR(TIM4_BASE) = 1u;  /* load PSC and ARR */
    TIM_SR(TIM4_BASE) = 0;
    TIM_DIER(TIM4_BASE) = 1u; /* update interrupt */
    NVIC_IPR8(IRQ_TIM4) = 0x60;
    NVIC_ISER(IRQ_TIM4 / 32) = 1u << (IRQ_TIM4 % 32);
}

static void systick(void)
{
    g_tick_cycles = g_core_hz / TICK_HZ;
    SYST_RVR = g_tick_cycles - 1u;
    SYST_CVR = 0;
    SCB_SHPR3 = (SCB_SHPR3 & 0x00FFFFFFu) | (0x80u << 24);
    SYST_CSR = 0x7u; /* processor clock, interrupt, enable */
}

static void uart_pump(void)
{
    uint8_t b;
    for (int i = 0; i < 64 && (USART_SR(USART1_BASE) & USART_SR_TXE); i++) {
        if (!fw_isr_uart_tx(&g_fw, &b))
            return;
        USART_DR(USART1_BASE) = b;
    }
}

/* LED: 1 Hz blink no session, steady in a session, 5 Hz with a latched fault */
static void led(void)
{
    uint32_t ms = hal_micros() / 1000u;
    switch (fw_led_state(&g_fw)) {
    case 0: hal_led((ms / 500u) & 1u); break;
    case 1: hal_led(true); break;
    default: hal_led((ms / 100u) & 1u); break;
    }
}

int main(void)
{
    clocks();
    pins();
    fw_init(&g_fw);
    adc();
    uart();
    step_timer();
    systick();
    hal_drivers_enable(true);
    for (;;) {
        fw_poll(&g_fw);
        uart_pump();
        led();
        /* sleep until the next interrupt (SysTick every 250 us, a step tick, a byte) */
        __asm__ volatile("wfi");
    }
}

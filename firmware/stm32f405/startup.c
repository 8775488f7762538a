/* Reset handler and vector table for the STM32F405 (82 interrupts, RM0090 table 61). */
#include <stdint.h>
#include "regs.h"

extern uint32_t _sidata[], _sdata[], _edata[], _sbss[], _ebss[], _estack;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);
void SysTick_Handler(void);
void USART1_IRQHandler(void);
void TIM4_IRQHandler(void);
void HardFault_Handler(void);

void Default_Handler(void)
{
    for (;;) {
    }
}

/* A fault in the firmware itself: the board's reset puts the motors' drivers back to
 * disabled (their enable line has a pull-up), so looping here is safe; the host's link
 * watchdog sees the silence. */
void HardFault_Handler(void)
{
    for (;;) {
    }
}

void Reset_Handler(void)
{
    /* the linker's section bounds, as addresses (they are not C objects) */
    uintptr_t n_data = ((uintptr_t)_edata - (uintptr_t)_sdata) / 4u;
    uintptr_t n_bss = ((uintptr_t)_ebss - (uintptr_t)_sbss) / 4u;
    for (uintptr_t i = 0; i < n_data; i++)
        _sdata[i] = _sidata[i];
    for (uintptr_t i = 0; i < n_bss; i++)
        _sbss[i] = 0;
    SCB_CPACR |= 0xFu << 20; /* CP10, CP11: the FPU */
    __asm__ volatile("dsb\n isb" ::: "memory");
    (void)main();
    for (;;) {
    }
}

#define NIRQ 82
typedef void (*vector_t)(void);

__attribute__((section(".isr_vector"), used))
const vector_t vector_table[16 + NIRQ] = {
    (vector_t)(uintptr_t)&_estack,
    Reset_Handler,
    Default_Handler,   /* NMI */
    HardFault_Handler,
    Default_Handler,   /* MemManage */
    Default_Handler,   /* BusFault */
    Default_Handler,   /* UsageFault */
    0, 0, 0, 0,
    Default_Handler,   /* SVCall */
    Default_Handler,   /* DebugMon */
    0,
    Default_Handler,   /* PendSV */
    SysTick_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 0.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 4.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 8.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 12.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 16.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 20.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 24.. */
    Default_Handler, Default_Handler, TIM4_IRQHandler, Default_Handler, /* IRQ 28.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 32.. */
    Default_Handler, USART1_IRQHandler, Default_Handler, Default_Handler, /* IRQ 36.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 40.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 44.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 48.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 52.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 56.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 60.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 64.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 68.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 72.. */
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, /* IRQ 76.. */
    Default_Handler, Default_Handler, /* IRQ 80.. */
};

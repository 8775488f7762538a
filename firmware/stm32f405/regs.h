/* Hand-written register definitions for the STM32F405 (RM0090), only what this port uses.
 * Written for this project rather than taken from a vendor header, so the build needs
 * nothing beyond Debian's gcc-arm-none-eabi and libnewlib-arm-none-eabi. */
#ifndef TEAPLUCK_REGS_H
#define TEAPLUCK_REGS_H
#include <stdint.h>

#define REG(addr) (*(volatile uint32_t *)(addr))

/* RCC (0x4002 3800) */
#define RCC_BASE      0x40023800u
#define RCC_CR        REG(RCC_BASE + 0x00)
#define RCC_PLLCFGR   REG(RCC_BASE + 0x04)
#define RCC_CFGR      REG(RCC_BASE + 0x08)
#define RCC_AHB1ENR   REG(RCC_BASE + 0x30)
#define RCC_APB2ENR   REG(RCC_BASE + 0x44)
#define RCC_CR_HSION  (1u << 0)
#define RCC_CR_HSIRDY (1u << 1)
#define RCC_CR_HSEON  (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON  (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)

/* Flash interface */
#define FLASH_ACR     REG(0x40023C00u)

/* GPIO ports */
#define GPIOA_BASE    0x40020000u
#define GPIOB_BASE    0x40020400u
#define GPIOC_BASE    0x40020800u
#define GPIO_MODER(b)   REG((b) + 0x00)
#define GPIO_OSPEEDR(b) REG((b) + 0x08)
#define GPIO_PUPDR(b)   REG((b) + 0x0C)
#define GPIO_IDR(b)     REG((b) + 0x10)
#define GPIO_BSRR(b)    REG((b) + 0x18)
#define GPIO_AFRH(b)    REG((b) + 0x24)

/* USART1 (0x4001 1000), APB2 */
#define USART1_BASE   0x40011000u
#define USART_SR(b)   REG((b) + 0x00)
#define USART_DR(b)   REG((b) + 0x04)
#define USART_BRR(b)  REG((b) + 0x08)
#define USART_CR1(b)  REG((b) + 0x0C)
#define USART_SR_ORE  (1u << 3)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE  (1u << 7)
#define USART_CR1_RE     (1u << 2)
#define USART_CR1_TE     (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_UE     (1u << 13)

/* ADC1 (0x4001 2000) */
#define ADC1_BASE     0x40012000u
#define ADC_SR        REG(ADC1_BASE + 0x00)
#define ADC_CR1       REG(ADC1_BASE + 0x04)
#define ADC_CR2       REG(ADC1_BASE + 0x08)
#define ADC_SMPR2     REG(ADC1_BASE + 0x10)
#define ADC_SQR1      REG(ADC1_BASE + 0x2C)
#define ADC_SQR3      REG(ADC1_BASE + 0x34)
#define ADC_DR        REG(ADC1_BASE + 0x4C)
#define ADC_CCR       REG(0x40012304u)
#define ADC_SR_EOC    (1u << 1)
#define ADC_CR2_ADON    (1u << 0)
#define ADC_CR2_SWSTART (1u << 30)

/* TIM4 (0x4000 0800), APB1: the step timer */
#define TIM4_BASE     0x40000800u
#define TIM_CR1(b)    REG((b) + 0x00)
#define TIM_DIER(b)   REG((b) + 0x0C)
#define TIM_SR(b)     REG((b) + 0x10)
#define TIM_EGR(b)    REG((b) + 0x14)
#define TIM_PSC(b)    REG((b) + 0x28)
#define TIM_ARR(b)    REG((b) + 0x2C)
#define RCC_APB1ENR   REG(RCC_BASE + 0x40)
#define IRQ_TIM4      30

/* Cortex-M4 system control */
#define SYST_CSR      REG(0xE000E010u)
#define SYST_RVR      REG(0xE000E014u)
#define SYST_CVR      REG(0xE000E018u)
#define SCB_ICSR      REG(0xE000ED04u)
#define SCB_VTOR      REG(0xE000ED08u)
#define SCB_SHPR3     REG(0xE000ED20u)
#define SCB_CPACR     REG(0xE000ED88u)
#define NVIC_ISER(n)  REG(0xE000E100u + 4u * (n))
#define NVIC_IPR8(n)  (*(volatile uint8_t *)(0xE000E400u + (n)))
#define ICSR_PENDSTSET (1u << 26)

#define IRQ_USART1    37

#endif

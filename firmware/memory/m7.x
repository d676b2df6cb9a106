/* The link map of a large Cortex-M7 part (FIRMWARE_LINK_MAP=m7; build.rs installs it as
 * OUT_DIR/memory.x): 2 MiB flash and 1 MiB SRAM (e.g. STM32H743: 2 MiB flash, 1 MiB SRAM
 * in several banks; i.MX RT1060: 1 MiB OCRAM). Used by firmware/scripts/measure.sh for the
 * memory-budget sweep. The code still runs on QEMU's Cortex-M4 (mps2-an386 has 4 MiB at
 * both addresses): the instruction counts carry over to an M7, its cycle counts do not. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 2048K
  RAM   : ORIGIN = 0x20000000, LENGTH = 1024K
}

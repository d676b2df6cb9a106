/* The default link map (FIRMWARE_LINK_MAP=m4; build.rs installs it as OUT_DIR/memory.x):
 * a realistic Cortex-M4F part with 1 MiB flash and 192 KiB SRAM, as on an STM32F4 (e.g.
 * STM32F407/417: 1 MiB flash, 128 KiB SRAM + 64 KiB CCM; here one contiguous region).
 * QEMU's mps2-an386 has 4 MiB at each address, so only these lengths make an over-budget
 * build fail: it does not link. FLASH starts at 0 because that is where mps2 boots (an
 * STM32 aliases its flash there too). RAM starts at the true bottom of QEMU's RAM so that
 * flip-link's stack overflows fault. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 192K
}

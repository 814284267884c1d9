/* QEMU mps2-an500 (Cortex-M7): 4 MiB of code memory at 0x0, 4 MiB of RAM at
   0x20000000. The upper 2 MiB of the code memory are the model partition: QEMU
   loads the 2 MiB flash image (`a3 flash`) there with -device loader, so the
   same flash.bin boots the host firmware-sim and this firmware. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 2M
  MODEL : ORIGIN = 0x00200000, LENGTH = 2M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}

_model_start = ORIGIN(MODEL);
_model_len = LENGTH(MODEL);

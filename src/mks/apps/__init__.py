"""Applications built on the kernel, such as the ORC pipeline behind ``mks demo``."""

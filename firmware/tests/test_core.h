/* The core's unit tests, shared by the host build (sanitizers) and the QEMU build (semihosting). */
#ifndef FW_TEST_CORE_H
#define FW_TEST_CORE_H

/* provided by the platform: write one NUL-terminated line fragment */
void test_write(const char *s);
/* run every test; returns the number of failed checks */
int fw_run_tests(void);

#endif

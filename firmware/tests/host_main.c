/* Host runner of the core's unit tests (make firmware-test: UBSan + ASan); exit status = failed checks. */
#include <stdio.h>

#include "test_core.h"

void test_write(const char *s) { fputs(s, stdout); }

int main(void) { return fw_run_tests(); }

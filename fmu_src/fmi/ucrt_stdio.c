/* ucrt_stdio.c: snprintf and vsnprintf for a Windows binary linked with the Universal C Runtime alone.
 *
 * The shipped Windows binaries (pcw fmu build) link no C runtime startup code and no MinGW-w64 support library:
 * their only import is ucrtbase.dll, which initialises itself when it is loaded. Every C library function the
 * FMU calls is exported by ucrtbase.dll except these two, which the UCRT's own headers define inline over
 * __stdio_common_vsprintf. This file gives them that definition, with the C99 semantics (the return value is
 * the length the full text would have; the output is always terminated when n > 0).
 *
 * It compiles to nothing unless PCW_UCRT_ONLY is defined: a build with MSVC or a complete MinGW-w64 toolchain
 * (sources/README.md) takes both functions from its own C library. */
#if defined(_WIN32) && defined(PCW_UCRT_ONLY)
#include <stdarg.h>
#include <stddef.h>

/* ucrtbase.dll's formatting entry point; the option asks for C99 snprintf behaviour
 * (_CRT_INTERNAL_PRINTF_STANDARD_SNPRINTF_BEHAVIOR in the UCRT's corecrt_stdio_config.h). */
int __cdecl __stdio_common_vsprintf(unsigned long long options, char *buffer, size_t count, const char *format,
                                    void *locale, va_list args);
enum { STANDARD_SNPRINTF_BEHAVIOR = 0x2 };

int __cdecl vsnprintf(char *buffer, size_t count, const char *format, va_list args)
{
    int length = __stdio_common_vsprintf(STANDARD_SNPRINTF_BEHAVIOR, buffer, count, format, NULL, args);
    return length < 0 ? -1 : length;
}

int __cdecl snprintf(char *buffer, size_t count, const char *format, ...)
{
    va_list args;
    int length;
    va_start(args, format);
    length = vsnprintf(buffer, count, format, args);
    va_end(args);
    return length;
}
#else
typedef int pcw_ucrt_stdio_unused; /* ISO C: a translation unit declares something */
#endif

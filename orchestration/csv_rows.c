/* The rows of results.csv in C: each value as "%.17g" (the 17 significant digits that give the double back), the
 * bytes Python's "%.17g" % value gives, NaN as "nan" whatever its sign bit (as Python prints it), a comma between
 * values and a newline after each row. orchestration/results.py formats the same in Python where this is not
 * built. */
#include <stddef.h>
#include <stdio.h>
#include <string.h>

/* Longest "%.17g": sign, 17 digits, the point, "e-308": 24 characters; with its comma or newline, 25. */
#define PPC_CSV_VALUE_MAX 25

size_t ppc_csv_capacity(size_t rows, size_t columns)
{
    return rows * columns * PPC_CSV_VALUE_MAX + 1;
}

/* Writes rows x columns values of the row-major table into text (ppc_csv_capacity bytes); returns the bytes
 * written, without a terminating zero. */
size_t ppc_format_csv(const double *table, size_t rows, size_t columns, char *text)
{
    char *end = text;
    for (size_t i = 0; i < rows; ++i) {
        for (size_t j = 0; j < columns; ++j) {
            const double value = table[i * columns + j];
            if (value != value) {
                memcpy(end, "nan", 3);
                end += 3;
            } else {
                end += sprintf(end, "%.17g", value);
            }
            *end++ = j + 1 < columns ? ',' : '\n';
        }
    }
    return (size_t)(end - text);
}

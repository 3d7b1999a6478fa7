/* @@MAGIC@@: @@NAME@@ integer graph constants (toolchain @@VERSION@@; generated, do not edit) */
#ifndef @@GUARD@@
#define @@GUARD@@

#include <stdint.h>

/* The integer graph, op by op (toolchain/fixedpoint/graph.py defines each op):
@@OP_LINES@@
 */

/* The arithmetic (manifest.json's arithmetic section): formats of every tensor, a word w
 * standing for w * 2^-EXP; shifts are right shifts, a negative one shifts left. */
@@DECLARATIONS@@

/* Every parameter as a constant array; a file that needs only the numbers above (the HLS
 * layer table) defines @@ONLY@@ before including this one. */
#ifndef @@ONLY@@
@@ARRAYS@@
#endif /* @@ONLY@@ */

#endif /* @@GUARD@@ */

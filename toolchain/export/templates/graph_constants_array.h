/* @@PARAM@@: @@DEPTH@@ x @@BITS@@ bits, @@FORMAT@@@@NOTE@@ */
#define @@ID@@_DEPTH @@DEPTH@@
#define @@ID@@_BITS @@BITS@@
#define @@ID@@_EXP @@EXP@@
static const @@C_TYPE@@ @@ID@@[@@DEPTH@@] = {
@@ROWS@@
};

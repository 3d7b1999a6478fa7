-- @@MAGIC@@: @@NAME@@ integer graph constants (toolchain @@VERSION@@; generated, do not edit)
library ieee;
use ieee.numeric_std.all;

package @@PACKAGE@@ is
  -- The arithmetic (manifest.json's arithmetic section): formats of every tensor, a word w
  -- standing for w * 2**(-EXP); shifts are right shifts, a negative one shifts left.
@@DECLARATIONS@@
end package @@PACKAGE@@;

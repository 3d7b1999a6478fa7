  -- @@PARAM@@: @@DEPTH@@ x @@BITS@@ bits, @@FORMAT@@@@NOTE@@
  constant @@ID@@_DEPTH : natural := @@DEPTH@@;
  constant @@ID@@_BITS : natural := @@BITS@@;
  constant @@ID@@_EXP : integer := @@EXP@@;
  type @@LOWER_ID@@_words is array (0 to @@LAST@@) of integer range @@MIN@@ to @@MAX@@;
  constant @@ID@@ : @@LOWER_ID@@_words := (
@@ROWS@@
  );
